"""Agents: shipped checkpoints, imported (uploaded) agents and the agents finished jobs made."""

from typing import Annotated, Any, Literal

from fastapi import APIRouter, File, Form, Response, UploadFile
from starlette.concurrency import run_in_threadpool

from app.api.deps import ServiceDep
from app.models import AgentPublic

router = APIRouter(prefix="/agents", tags=["agents"])


@router.get("", response_model=list[AgentPublic])
async def list_agents(service: ServiceDep, layout: str | None = None):
    """Every agent, or those of one layout. Answered on the event loop from the service's cached listing (about a
    millisecond), serialised directly: the list is already in the response model's shape."""
    if layout is not None:
        service.layout(layout)
    return Response(service.agents_json(layout=layout), media_type="application/json")


@router.post("/import", response_model=AgentPublic, status_code=201)
async def import_agent(
    service: ServiceDep,
    file: Annotated[UploadFile, File(description="an ONNX graph (.onnx) or safetensors weights of batlab's network")],
    layout: Annotated[str, Form(max_length=64, description="the kitchen it plays")],
    name: Annotated[str, Form(max_length=64, description="its name: the agent becomes <layout>/<name>")],
    format: Annotated[str | None, Form(description="onnx or safetensors (default: from the file name)")] = None,
    obs_layout: Annotated[Literal["channels-first", "channels-last"], Form()] = "channels-first",
    flatten: Annotated[bool, Form(description="ONNX: the graph reads flattened observations")] = False,
    output: Annotated[Literal["logits", "probs", "log-probs"], Form()] = "logits",
    value_output: Annotated[str, Form(max_length=200, description="auto, none or the value output's name")] = "auto",
):
    """Upload a foreign agent: checked on its layout (observation shape, 6 actions, finite outputs on the start
    state) and stored beside a sidecar, or refused (400) naming the problem, with nothing stored. Python policies
    are refused: the dashboard never runs uploaded code. Listed in every picker at once."""
    data = await file.read(service.settings.max_upload_bytes + 1)  # never more than one byte over the limit
    options = {"format": format, "obs_layout": obs_layout, "flatten": flatten, "output": output,
               "value_output": value_output}
    return await run_in_threadpool(service.import_agent, data, filename=file.filename, layout=layout, name=name,
                                   options=options)


@router.get("/{agent_id:path}", response_model=dict[str, Any])
def get_agent(agent_id: str, service: ServiceDep):
    """The agent's sidecar: layout, algorithm, seed, steps, training arguments, evaluated score."""
    return service.agent(agent_id)
