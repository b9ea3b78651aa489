"""The GUI panel: one builder per folder that creates its controls once and returns their handles, and the view
functions that show the workspace in them (text, dropdown choices, plotly figures)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import plotly.graph_objects as go
import viser

from app.scene.state import Workspace, describe_units
from app.scene.style import HEAT_KINDS, MODES, NO_CHOICE, SELF_PLAY, SPEEDS
from app.settings import Settings
from core.attack.report import heatmap_figure

if TYPE_CHECKING:
    from viser._gui_handles import GuiProgressBarHandle  # not exported by viser

PLOT_CONFIG = {"displayModeBar": False}
BAR_COLOURS = ["#888", "#3a6ed8", "#d84a3a"]  # clean, yours, attack


@dataclass
class KitchenPanel:
    layout: viser.GuiDropdownHandle
    agent: viser.GuiDropdownHandle
    mode: viser.GuiButtonGroupHandle
    mode_label: viser.GuiMarkdownHandle
    clear: viser.GuiButtonHandle


@dataclass
class AttackPanel:
    compute: viser.GuiButtonHandle
    heat: viser.GuiDropdownHandle
    apply: viser.GuiButtonHandle
    heatmap: viser.GuiPlotlyHandle


@dataclass
class ComparePanel:
    games: viser.GuiNumberHandle
    steps: viser.GuiNumberHandle
    partner: viser.GuiDropdownHandle
    compare: viser.GuiButtonHandle
    bars: viser.GuiPlotlyHandle


@dataclass
class ReplayPanel:
    game: viser.GuiDropdownHandle
    time: viser.GuiSliderHandle
    play: viser.GuiButtonHandle
    speed: viser.GuiDropdownHandle
    score: viser.GuiMarkdownHandle


@dataclass
class BatPanel:
    steps: viser.GuiNumberHandle
    start: viser.GuiButtonHandle
    progress: GuiProgressBarHandle
    curve: viser.GuiPlotlyHandle
    job_text: viser.GuiMarkdownHandle
    before_after: viser.GuiButtonHandle


@dataclass
class GalleryPanel:
    name: viser.GuiTextHandle
    save: viser.GuiButtonHandle
    saved: viser.GuiDropdownHandle
    load: viser.GuiButtonHandle


@dataclass
class Panels:
    """Every control of the GUI panel, by folder."""

    status: viser.GuiMarkdownHandle
    kitchen: KitchenPanel
    attack: AttackPanel
    compare: ComparePanel
    replay: ReplayPanel
    bat: BatPanel
    gallery: GalleryPanel


def build_kitchen_panel(gui: viser.GuiApi, layouts: list[str], layout: str) -> KitchenPanel:
    with gui.add_folder("Kitchen"):
        return KitchenPanel(gui.add_dropdown("Layout", tuple(layouts), initial_value=layout),
                            gui.add_dropdown("Agent", (NO_CHOICE,)), gui.add_button_group("Click puts", MODES),
                            gui.add_markdown("Click mode: **onion**"), gui.add_button("Clear the kitchen"))


def build_attack_panel(gui: viser.GuiApi) -> AttackPanel:
    with gui.add_folder("Attack"):
        return AttackPanel(gui.add_button("Compute attack heatmap"),
                           gui.add_dropdown("Overlay", HEAT_KINDS, initial_value="off"),
                           gui.add_button("Apply the attack's top state"),
                           gui.add_plotly(go.Figure(), aspect=1.1, visible=False, config=PLOT_CONFIG))


def build_compare_panel(gui: viser.GuiApi, limits: Settings) -> ComparePanel:
    with gui.add_folder("Compare"):
        return ComparePanel(
            gui.add_number("Games", min(32, limits.max_games), min=1, max=limits.max_games, step=1),
            gui.add_number("Steps", min(400, limits.max_steps), min=1, max=limits.max_steps, step=1),
            gui.add_dropdown("Partner", (SELF_PLAY,), initial_value=SELF_PLAY),
            gui.add_button("Compare yours with the attack"),
            gui.add_plotly(go.Figure(), aspect=1.4, visible=False, config=PLOT_CONFIG))


def build_replay_panel(gui: viser.GuiApi) -> ReplayPanel:
    with gui.add_folder("Replay"):
        return ReplayPanel(gui.add_dropdown("Game", ("yours", "attack", "clean"), initial_value="yours"),
                           gui.add_slider("Timestep", min=0, max=1, step=1, initial_value=0, disabled=True),
                           gui.add_button("Play / pause"), gui.add_dropdown("Speed", tuple(SPEEDS), initial_value="1x"),
                           gui.add_markdown(""))


def build_bat_panel(gui: viser.GuiApi) -> BatPanel:
    with gui.add_folder("BAT defense"):
        return BatPanel(gui.add_number("Fine-tune steps", 1_000_000, min=1_000, max=20_000_000, step=1_000),
                        gui.add_button("Start BAT job for this agent"), gui.add_progress_bar(0.0, visible=False),
                        gui.add_plotly(go.Figure(), aspect=1.6, visible=False, config=PLOT_CONFIG),
                        gui.add_markdown(""), gui.add_button("Before / after on this kitchen"))


def build_gallery_panel(gui: viser.GuiApi) -> GalleryPanel:
    with gui.add_folder("Gallery"):
        return GalleryPanel(gui.add_text("Name", "my scenario"), gui.add_button("Save this kitchen"),
                            gui.add_dropdown("Saved", (NO_CHOICE,)), gui.add_button("Load"))


def build_panels(gui: viser.GuiApi, *, layouts: list[str], layout: str, limits: Settings) -> Panels:
    """The whole panel, top to bottom: a title, the workspace's status line, then one folder per task."""
    gui.add_markdown("**batlab**: place objects, see the attack, compare, replay, defend.")
    status = gui.add_markdown("")
    return Panels(status, build_kitchen_panel(gui, layouts, layout), build_attack_panel(gui),
                  build_compare_panel(gui, limits), build_replay_panel(gui), build_bat_panel(gui),
                  build_gallery_panel(gui))


# ---------------------------------------------------------------------- views


def show_choices(panels: Panels, state: Workspace, *, layouts: list[str], agents: list[str], partners: list[str],
                 saved: list[str]) -> None:
    """The dropdowns: the layouts, the layout's agents and partners, and the saved scenarios, each showing the
    choice made."""
    if tuple(panels.kitchen.layout.options) != tuple(layouts):
        panels.kitchen.layout.options = tuple(layouts)
    panels.kitchen.agent.options = tuple(agents) or (NO_CHOICE,)
    panels.kitchen.agent.value = state.agent_id or NO_CHOICE
    panels.compare.partner.options = (SELF_PLAY, *partners)
    panels.compare.partner.value = state.partner_id or SELF_PLAY
    if panels.kitchen.layout.value != state.layout_name:
        panels.kitchen.layout.value = state.layout_name
    panels.gallery.saved.options = tuple(saved) or (NO_CHOICE,)
    panels.attack.heat.value = state.heat_kind


def show_status(status: viser.GuiMarkdownHandle, state: Workspace, units: list[dict[str, Any]], budget: int) -> None:
    """Layout, agent, partner, the units placed against the budget, and the last refusal in red."""
    partner = f" with partner **{state.partner_id}**" if state.partner_id else ""
    text = (f"**{state.layout_name}**, agent **{state.agent_id or 'none'}**{partner}  \nunits "
            f"**{len(units)} / {budget}**: {describe_units(units)}")
    if state.message:
        text += f"  \n<span style='color:#c00'>{state.message}</span>"
    status.content = text


def show_heatmap(panel: AttackPanel, state: Workspace) -> None:
    """The attack's J per cell for the overlay's unit kind (onion while the overlay is off); hidden before an
    attack."""
    panel.heatmap.visible = state.attack is not None
    if state.attack is None:
        return
    kind = state.heat_kind if state.heat_kind != "off" else "onion"
    figure = heatmap_figure(state.layout, state.attack, kinds=[kind])
    figure.update_layout(width=None, height=280, title=None, margin={"l": 10, "r": 10, "t": 30, "b": 10})
    panel.heatmap.figure = figure


def show_comparison(panel: ComparePanel, comparison: dict[str, dict[str, Any]]) -> None:
    """Bars of the clean, the user's and the attack's score (mean +- s.e.), their units on hover."""
    panel.bars.visible = bool(comparison)
    if not comparison:
        return
    names = list(comparison)
    figure = go.Figure(go.Bar(
        x=names, y=[comparison[n]["mean"] for n in names],
        error_y={"type": "data", "array": [comparison[n]["se"] for n in names]},
        marker_color=BAR_COLOURS[: len(names)],
        hovertext=[", ".join(f"{u['kind']}@({u['x']},{u['y']})" for u in comparison[n]["units"]) or "no units"
                   for n in names]))
    first = comparison[names[0]]
    play = f"with {first['partner']}" if first.get("partner") else "self-play"
    figure.update_layout(title={"text": "Score: clean, yours, attack", "font": {"size": 13}}, height=260,
                         margin={"l": 10, "r": 10, "t": 32, "b": 10},
                         xaxis={"title": {"text": f"{play}, {first['games']} games x {first['steps']} steps",
                                          "font": {"size": 11}}, "automargin": True},
                         yaxis={"title": {"text": "score (mean ± s.e.)", "font": {"size": 11}}, "automargin": True})
    panel.bars.figure = figure


def show_time(panel: ReplayPanel, state: Workspace) -> None:
    """The replay's slider and the score so far at the frame shown."""
    frames = state.replay_frames
    panel.time.disabled = not frames
    if not frames:
        panel.score.content = "no replay loaded (run a comparison)"
        return
    panel.time.max = len(frames) - 1
    panel.time.value = state.replay_t
    frame = frames[state.replay_t]
    panel.score.content = f"t = {frame['timestep']} / {len(frames) - 1}, score so far **{frame['score_so_far']}**"


def show_job(panel: BatPanel, job: dict[str, Any]) -> None:
    """A BAT job's status, progress and learning curves (kick-start validation loss, fine-tune score)."""
    panel.progress.visible = True
    panel.progress.value = 100.0 * job["progress"]
    text = f"job {job['id']}: **{job['status']}** ({job['stage']}), {100 * job['progress']:.0f}%"
    if job["result_agent"]:
        evaluation = job["result"]["evaluation"]
        text += f"  \nnew agent **{job['result_agent']}**: {evaluation['mean']:.1f} +- {evaluation['se']:.1f}"
    if job["error"]:
        text += f"  \nerror: {job['error']}"
    panel.job_text.content = text
    figure = job_curves(job["metrics"])
    panel.curve.figure = figure
    panel.curve.visible = bool(figure.data)


def job_curves(metrics: list[dict[str, Any]]) -> go.Figure:
    """Fine-tune score per env step (bottom and left axes) and kick-start validation loss per epoch (top and right
    axes; bottom and left while there is no fine-tune yet), each axis titled, the legend below the plot."""
    fine = [m for m in metrics if m.get("stage") == "finetune" and "charts/episode_score" in m]
    kick = [m for m in metrics if m.get("stage") == "kickstart" and "val_loss" in m]
    figure = go.Figure()
    layout: dict[str, Any] = {}

    def axis(text: str, **placement: str) -> dict[str, Any]:
        return {"title": {"text": text, "font": {"size": 11}}, "automargin": True, **placement}

    if fine:
        figure.add_trace(go.Scatter(x=[m["global_step"] for m in fine], y=[m["charts/episode_score"] for m in fine],
                                    name="fine-tune score"))
        layout |= {"xaxis": axis("fine-tune env steps"), "yaxis": axis("episode score")}
    if kick:
        on_top = bool(fine)  # beside the fine-tune's axes, or in their place
        figure.add_trace(go.Scatter(x=[m["epoch"] for m in kick], y=[m["val_loss"] for m in kick],
                                    name="kick-start val loss", xaxis="x2" if on_top else "x",
                                    yaxis="y2" if on_top else "y"))
        if on_top:
            layout |= {"xaxis2": axis("kick-start epoch", overlaying="x", side="top"),
                       "yaxis2": axis("val loss", overlaying="y", side="right")}
        else:
            layout |= {"xaxis": axis("kick-start epoch"), "yaxis": axis("val loss")}
    figure.update_layout(height=260, margin={"l": 10, "r": 10, "t": 10, "b": 10}, showlegend=True,
                         legend={"orientation": "h", "x": 0, "yref": "container", "y": 0, "yanchor": "bottom"},
                         **layout)
    return figure


def show_before_after(panel: BatPanel, parent: str, child: str, results: dict[str, dict[str, Any]]) -> None:
    before, after = results["before"], results["after"]
    panel.job_text.content = (f"on this kitchen: **{parent}** {before['mean']:.1f} +- {before['se']:.1f}  \n"
                              f"**{child}** {after['mean']:.1f} +- {after['se']:.1f}")
