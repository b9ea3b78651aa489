"""The GUI callbacks of one client's view: each control calls one ``Workspace`` method; what the user got wrong is
shown in the status line and, to the user who did it, as a notification."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from app.placement import SPEEDS
from app.scene.panels import (
    SIDE_BY_SIDE,
    AttackPanel,
    BatPanel,
    ComparePanel,
    CurvePanel,
    GalleryPanel,
    KitchenPanel,
    ReplayPanel,
    StrongestPanel,
)
from app.scene.style import NO_CHOICE, SELF_PLAY
from app.service import NotFound
from core.defense.config import BAT_RECIPES
from core.errors import Refused

if TYPE_CHECKING:
    from app.scene.view import ClientView


def guard(view: ClientView, client: Any, title: str, action: Callable[[], object], *,
          working: str | None = None) -> object:
    """Run a GUI action; a refusal (ValueError, NotFound) is shown, not raised. ``working``: a loading
    notification shown while the action runs (the panel's progress line says which stage and how long)."""
    note = client.add_notification(title, working, loading=True, with_close_button=False) if (
        working and client is not None) else None
    try:
        return action()
    except (ValueError, NotFound) as error:
        view.workspace.refuse(f"{title}: {error}")
        if client is not None:
            client.add_notification(title, str(error), auto_close_seconds=5.0, color="red")
        return None
    finally:
        if note is not None:
            note.remove()


def refuse_in_demo(what: str) -> None:
    raise Refused(f"read-only demo mode: only the presenter may {what}")


def wire_kitchen(view: ClientView, panel: KitchenPanel) -> None:
    ws = view.workspace

    @panel.layout.on_update
    def _(event) -> None:
        if event.client is not None and panel.layout.value != ws.layout_name:
            guard(view, event.client, "Layout", lambda: ws.set_layout(panel.layout.value))

    @panel.agent.on_update
    def _(event) -> None:
        if event.client is not None and panel.agent.value not in (NO_CHOICE, ws.agent_id):
            guard(view, event.client, "Agent", lambda: ws.set_agent(panel.agent.value))

    @panel.mode.on_click
    def _(event) -> None:
        guard(view, event.client, "Click mode", lambda: ws.set_mode(panel.mode.value))

    @panel.undo.on_click
    def _(event) -> None:
        guard(view, event.client, "Undo", ws.undo)

    @panel.clear.on_click
    def _(event) -> None:
        guard(view, event.client, "Clear", lambda: ws.set_units([]))


def wire_attack(view: ClientView, panel: AttackPanel) -> None:
    ws = view.workspace

    @panel.compute.on_click
    def _(event) -> None:
        guard(view, event.client, "Attack", ws.compute_attack, working="scoring every unit (see the panel's "
                                                                          "progress line)")

    @panel.heat.on_update
    def _(event) -> None:
        if event.client is not None:
            guard(view, event.client, "Overlay", lambda: ws.set_heat_kind(panel.heat.value))

    @panel.value.on_update
    def _(event) -> None:
        if event.client is not None and panel.value.value != ws.heat_value:
            guard(view, event.client, "Colour by", lambda: ws.set_heat_value(panel.value.value),
                  working=f"computing {panel.value.value} (see the panel's progress line)")

    @panel.apply.on_click
    def _(event) -> None:
        guard(view, event.client, "Attack", ws.apply_attack_state)


def wire_compare(view: ClientView, panel: ComparePanel) -> None:
    ws = view.workspace

    @panel.partner.on_update
    def _(event) -> None:
        chosen = None if panel.partner.value == SELF_PLAY else panel.partner.value
        if event.client is not None and chosen != ws.partner_id:
            guard(view, event.client, "Partner", lambda: ws.set_partner(chosen))

    @panel.compare.on_click
    def _(event) -> None:
        guard(view, event.client, "Compare",
              lambda: ws.compare(games=int(panel.games.value), steps=int(panel.steps.value)),
              working="evaluating three start states (see the panel's progress line)")


def wire_replay(view: ClientView, panel: ReplayPanel) -> None:
    ws = view.workspace

    @panel.game.on_update
    def _(event) -> None:
        if event.client is None or not ws.comparison:
            return
        names = list(ws.comparison) if panel.game.value == SIDE_BY_SIDE else [panel.game.value]
        guard(view, event.client, "Replay",
              lambda: ws.show_games({n: ws.comparison[n]["trajectory_id"] for n in names}))

    @panel.time.on_update
    def _(event) -> None:
        if event.client is not None and ws.replay is not None and int(panel.time.value) != ws.replay.t:
            ws.show_frame(int(panel.time.value))

    @panel.play.on_click
    def _(event) -> None:
        guard(view, event.client, "Replay", ws.toggle_play)

    @panel.step.on_click
    def _(event) -> None:
        if ws.replay is not None:
            ws.show_frame(ws.replay.t + int(panel.step.value))

    @panel.speed.on_update
    def _(event) -> None:
        if event.client is not None and panel.speed.value in SPEEDS and panel.speed.value != ws.speed:
            guard(view, event.client, "Speed", lambda: ws.set_speed(panel.speed.value))

    @panel.close.on_click
    def _(event) -> None:
        ws.close_replay()


def wire_bat(view: ClientView, panel: BatPanel, compare: ComparePanel) -> None:
    ws = view.workspace

    @panel.recipe.on_update
    def _(_event) -> None:
        panel.steps.value = BAT_RECIPES[panel.recipe.value].steps

    @panel.start.on_click
    def _(event) -> None:
        guard(view, event.client, "BAT",
              lambda: ws.start_bat_job(steps=int(panel.steps.value), recipe=panel.recipe.value) if not view.demo
              else refuse_in_demo("start a BAT job"))

    @panel.before_after.on_click
    def _(event) -> None:
        guard(view, event.client, "Before / after",
              lambda: view.show_before_after(ws.before_after(games=int(compare.games.value),
                                                             steps=int(compare.steps.value))),
              working="evaluating the agent before and after BAT")


def wire_gallery(view: ClientView, panel: GalleryPanel) -> None:
    ws = view.workspace

    @panel.save.on_click
    def _(event) -> None:
        saved = guard(view, event.client, "Save", lambda: ws.save_scenario(panel.name.value) if not view.demo
                      else refuse_in_demo("save a scenario"))
        if isinstance(saved, dict):
            view.saved(saved)

    @panel.card.on_click
    def _(event) -> None:
        guard(view, event.client, "Failure card", view.download_card, working="making the failure card")

    @panel.video.on_click
    def _(event) -> None:
        guard(view, event.client, "Video", view.download_video, working="drawing the game")

    @panel.load.on_click
    def _(event) -> None:
        if panel.saved.value != NO_CHOICE:
            guard(view, event.client, "Load", lambda: ws.load_scenario(int(panel.saved.value.split(":")[0])))


def wire_strongest(view: ClientView, panel: StrongestPanel, compare: ComparePanel) -> None:
    ws = view.workspace

    @panel.compute.on_click
    def _(event) -> None:
        guard(view, event.client, "Strongest attack", ws.compute_strongest,
              working="racing candidate states in real games (see the panel's progress line)")

    @panel.apply.on_click
    def _(event) -> None:
        guard(view, event.client, "Strongest attack", ws.apply_strongest_state,
              working="the strongest attack's state (computed first if needed)")

    @panel.compare.on_click
    def _(event) -> None:
        guard(view, event.client, "Compare",
              lambda: ws.compare(games=int(compare.games.value), steps=int(compare.steps.value), strongest=True),
              working="evaluating four start states (see the panel's progress line)")


def wire_curve(view: ClientView, panel: CurvePanel) -> None:
    @panel.compute.on_click
    def _(event) -> None:
        guard(view, event.client, "Budget curve", view.workspace.compute_budget_curve,
              working="every attack method at every budget (see the panel's progress line)")


def wire_panels(view: ClientView) -> None:
    """Connect every folder's controls to the view's workspace."""
    gui = view.gui
    wire_kitchen(view, gui.kitchen)
    wire_attack(view, gui.attack)
    wire_compare(view, gui.compare)
    wire_replay(view, gui.replay)
    wire_bat(view, gui.bat, gui.compare)
    wire_gallery(view, gui.gallery)
    wire_strongest(view, gui.strongest, gui.compare)
    wire_curve(view, gui.curve)
