"""The GUI callbacks: each control's ``on_update`` / ``on_click`` calls one ``KitchenScene`` method; what the user
got wrong is shown in the status line and as a notification."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from app.scene.panels import AttackPanel, BatPanel, ComparePanel, GalleryPanel, KitchenPanel, ReplayPanel
from app.scene.style import NO_CHOICE, SELF_PLAY
from app.service import NotFound

if TYPE_CHECKING:
    from app.scene.controller import KitchenScene


def refuse(scene: KitchenScene, client: Any, title: str, message: str) -> None:
    """Show a refusal in the status line and, to the user who caused it, as a notification."""
    scene.state.message = f"{title}: {message}"
    scene.refresh()
    if client is not None:
        client.add_notification(title, message, auto_close_seconds=5.0, color="red")


def guard(scene: KitchenScene, client: Any, title: str, action: Callable[[], object], *,
          working: str | None = None) -> None:
    """Run a GUI action; a refusal (ValueError, NotFound) is shown, not raised. ``working``: a loading
    notification shown while the action runs."""
    note = client.add_notification(title, working, loading=True) if (working and client is not None) else None
    try:
        action()
    except (ValueError, NotFound) as error:
        refuse(scene, client, title, str(error))
    finally:
        if note is not None:
            note.remove()


def wire_kitchen(scene: KitchenScene, panel: KitchenPanel) -> None:
    @panel.layout.on_update
    def _(event) -> None:
        if event.client is not None and panel.layout.value != scene.state.layout_name:
            guard(scene, event.client, "Layout", lambda: scene.set_layout(panel.layout.value))

    @panel.agent.on_update
    def _(event) -> None:
        if event.client is not None and panel.agent.value not in (NO_CHOICE, scene.state.agent_id):
            guard(scene, event.client, "Agent", lambda: scene.set_agent(panel.agent.value))

    @panel.mode.on_click
    def _(event) -> None:
        guard(scene, event.client, "Click mode", lambda: scene.set_mode(panel.mode.value))

    @panel.clear.on_click
    def _(event) -> None:
        scene.set_units([])


def wire_attack(scene: KitchenScene, panel: AttackPanel) -> None:
    @panel.compute.on_click
    def _(event) -> None:
        guard(scene, event.client, "Attack", scene.compute_attack, working="scoring every unit...")

    @panel.heat.on_update
    def _(event) -> None:
        if event.client is not None:
            guard(scene, event.client, "Overlay", lambda: scene.set_heat_kind(panel.heat.value))

    @panel.apply.on_click
    def _(event) -> None:
        guard(scene, event.client, "Attack", scene.apply_attack_state)


def wire_compare(scene: KitchenScene, panel: ComparePanel) -> None:
    @panel.partner.on_update
    def _(event) -> None:
        chosen = None if panel.partner.value == SELF_PLAY else panel.partner.value
        if event.client is not None and chosen != scene.state.partner_id:
            guard(scene, event.client, "Partner", lambda: scene.set_partner(chosen))

    @panel.compare.on_click
    def _(event) -> None:
        guard(scene, event.client, "Compare",
              lambda: scene.compare(games=int(panel.games.value), steps=int(panel.steps.value)),
              working="evaluating three start states...")


def wire_replay(scene: KitchenScene, panel: ReplayPanel) -> None:
    @panel.game.on_update
    def _(event) -> None:
        chosen = scene.state.comparison.get(panel.game.value)
        if event.client is not None and chosen is not None:
            guard(scene, event.client, "Replay", lambda: scene.load_replay(chosen["trajectory_id"]))

    @panel.time.on_update
    def _(event) -> None:
        if event.client is not None and int(panel.time.value) != scene.state.replay_t:
            scene.show_frame(int(panel.time.value))

    @panel.play.on_click
    def _(event) -> None:
        guard(scene, event.client, "Replay", scene.toggle_play)

    @panel.speed.on_update
    def _(event) -> None:
        scene.state.speed = panel.speed.value


def wire_bat(scene: KitchenScene, panel: BatPanel, compare: ComparePanel) -> None:
    @panel.start.on_click
    def _(event) -> None:
        guard(scene, event.client, "BAT", lambda: scene.start_bat_job(steps=int(panel.steps.value)))

    @panel.before_after.on_click
    def _(event) -> None:
        guard(scene, event.client, "Before / after",
              lambda: scene.before_after(games=int(compare.games.value), steps=int(compare.steps.value)))


def wire_gallery(scene: KitchenScene, panel: GalleryPanel) -> None:
    @panel.save.on_click
    def _(event) -> None:
        guard(scene, event.client, "Save", lambda: scene.save_scenario(panel.name.value))

    @panel.load.on_click
    def _(event) -> None:
        if panel.saved.value != NO_CHOICE:
            guard(scene, event.client, "Load", lambda: scene.load_scenario(int(panel.saved.value.split(":")[0])))


def wire_panels(scene: KitchenScene) -> None:
    """Connect every folder's controls to the scene."""
    gui = scene.gui
    wire_kitchen(scene, gui.kitchen)
    wire_attack(scene, gui.attack)
    wire_compare(scene, gui.compare)
    wire_replay(scene, gui.replay)
    wire_bat(scene, gui.bat, gui.compare)
    wire_gallery(scene, gui.gallery)
