"""The GUI panel: one builder per folder that creates its controls once and returns their handles, and the view
functions that show the workspace in them (text, dropdown choices, plotly figures)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import plotly.graph_objects as go
import viser

from app.placement import HEAT_KINDS, HEAT_VALUES, MODES, SPEEDS, describe_units, value_agreement
from app.scene.style import NO_CHOICE, SELF_PLAY, game_colour
from app.settings import Settings
from core.attack.budget import budget_curve_figure
from core.attack.report import heatmap_figure
from core.defense.config import BAT_RECIPES, DEFAULT_BAT_RECIPE

if TYPE_CHECKING:
    from viser._gui_handles import GuiProgressBarHandle  # not exported by viser

    from app.workspaces import Workspace

PLOT_CONFIG = {"displayModeBar": False}
SIDE_BY_SIDE = "side by side"
REPLAY_CHOICES = (SIDE_BY_SIDE, "yours", "attack", "clean")


@dataclass
class KitchenPanel:
    layout: viser.GuiDropdownHandle
    agent: viser.GuiDropdownHandle
    mode: viser.GuiButtonGroupHandle
    mode_label: viser.GuiMarkdownHandle
    undo: viser.GuiButtonHandle
    clear: viser.GuiButtonHandle


@dataclass
class AttackPanel:
    compute: viser.GuiButtonHandle
    heat: viser.GuiDropdownHandle
    value: viser.GuiDropdownHandle
    apply: viser.GuiButtonHandle
    heatmap: viser.GuiPlotlyHandle
    agreement: viser.GuiMarkdownHandle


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
    step: viser.GuiButtonGroupHandle
    speed: viser.GuiDropdownHandle
    score: viser.GuiMarkdownHandle
    race: viser.GuiPlotlyHandle
    close: viser.GuiButtonHandle


@dataclass
class BatPanel:
    recipe: viser.GuiDropdownHandle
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
    share: viser.GuiMarkdownHandle
    card: viser.GuiButtonHandle
    video: viser.GuiButtonHandle


@dataclass
class StrongestPanel:
    compute: viser.GuiButtonHandle
    apply: viser.GuiButtonHandle
    compare: viser.GuiButtonHandle
    text: viser.GuiMarkdownHandle


@dataclass
class CurvePanel:
    compute: viser.GuiButtonHandle
    text: viser.GuiMarkdownHandle
    figure: viser.GuiPlotlyHandle


@dataclass
class Panels:
    """Every control of the GUI panel, by folder."""

    status: viser.GuiMarkdownHandle
    task: viser.GuiMarkdownHandle
    task_bar: GuiProgressBarHandle
    kitchen: KitchenPanel
    attack: AttackPanel
    compare: ComparePanel
    replay: ReplayPanel
    bat: BatPanel
    gallery: GalleryPanel
    strongest: StrongestPanel
    curve: CurvePanel


def build_kitchen_panel(gui: viser.GuiApi, layouts: list[str], layout: str) -> KitchenPanel:
    with gui.add_folder("Kitchen"):
        return KitchenPanel(gui.add_dropdown("Layout", tuple(layouts), initial_value=layout),
                            gui.add_dropdown("Agent", (NO_CHOICE,)), gui.add_button_group("Click puts", MODES),
                            gui.add_markdown("Click mode: **onion**"), gui.add_button("Undo"),
                            gui.add_button("Clear the kitchen"))


def build_attack_panel(gui: viser.GuiApi) -> AttackPanel:
    with gui.add_folder("Attack"):
        return AttackPanel(gui.add_button("Compute attack heatmap"),
                           gui.add_dropdown("Overlay", HEAT_KINDS, initial_value="off"),
                           gui.add_dropdown("Colour by", HEAT_VALUES, initial_value="J",
                                            hint="J: first-order score; J_exact: the exact objective; true drop: "
                                                 "the score each unit costs, measured (16 x 800 paired games)"),
                           gui.add_button("Apply the attack's top state"),
                           gui.add_plotly(go.Figure(), aspect=1.1, visible=False, config=PLOT_CONFIG),
                           gui.add_markdown(""))


def build_strongest_panel(gui: viser.GuiApi) -> StrongestPanel:
    """Beside the paper's attack: the strongest attack (cheap scores propose, real games decide)."""
    with gui.add_folder("Strongest attack"):
        return StrongestPanel(gui.add_button("Compute the strongest attack"),
                              gui.add_button("Apply the strongest attack's state"),
                              gui.add_button("Compare yours with both attacks"), gui.add_markdown(""))


def build_curve_panel(gui: viser.GuiApi) -> CurvePanel:
    with gui.add_folder("Budget curve"):
        return CurvePanel(gui.add_button("Score against budget (epsilon 0-5)"), gui.add_markdown(""),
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
        return ReplayPanel(gui.add_dropdown("Game", REPLAY_CHOICES, initial_value=SIDE_BY_SIDE),
                           gui.add_slider("Timestep", min=0, max=1, step=1, initial_value=0, disabled=True),
                           gui.add_button("Play / pause"), gui.add_button_group("Step", ("-10", "-1", "+1", "+10")),
                           gui.add_dropdown("Speed", tuple(SPEEDS), initial_value="1x"), gui.add_markdown(""),
                           gui.add_plotly(go.Figure(), aspect=1.5, visible=False, config=PLOT_CONFIG),
                           gui.add_button("Back to my kitchen", visible=False))


def build_bat_panel(gui: viser.GuiApi) -> BatPanel:
    with gui.add_folder("BAT defense"):
        recipe = gui.add_dropdown("Recipe", tuple(BAT_RECIPES), initial_value=DEFAULT_BAT_RECIPE,
                                  hint="; ".join(f"{r.name}: {r.about}" for r in BAT_RECIPES.values()))
        steps = BAT_RECIPES[DEFAULT_BAT_RECIPE].steps  # the recipe's (core.defense.config); choosing one sets it
        return BatPanel(recipe, gui.add_number("Fine-tune steps", steps, min=1_000, max=20_000_000, step=1_000),
                        gui.add_button("Start BAT job for this agent"), gui.add_progress_bar(0.0, visible=False),
                        gui.add_plotly(go.Figure(), aspect=1.6, visible=False, config=PLOT_CONFIG),
                        gui.add_markdown(""), gui.add_button("Before / after on this kitchen"))


def build_gallery_panel(gui: viser.GuiApi) -> GalleryPanel:
    with gui.add_folder("Gallery and take-away"):
        return GalleryPanel(gui.add_text("Name", "my scenario"), gui.add_button("Save this kitchen"),
                            gui.add_dropdown("Saved", (NO_CHOICE,)), gui.add_button("Load"), gui.add_markdown(""),
                            gui.add_button("Download the failure card (HTML)"),
                            gui.add_button("Download your game (MP4)"))


def build_panels(gui: viser.GuiApi, *, layouts: list[str], layout: str, limits: Settings, title: str) -> Panels:
    """The whole panel, top to bottom: a title, the workspace's status line (always three lines, so nothing below
    it moves when a message appears), the work in progress, then one folder per task."""
    gui.add_markdown(title)
    status, task = gui.add_markdown(""), gui.add_markdown("")
    bar = gui.add_progress_bar(0.0)
    kitchen, attack = build_kitchen_panel(gui, layouts, layout), build_attack_panel(gui)
    strongest, curve = build_strongest_panel(gui), build_curve_panel(gui)  # beside the paper's attack
    return Panels(status, task, bar, kitchen, attack, build_compare_panel(gui, limits), build_replay_panel(gui),
                  build_bat_panel(gui), build_gallery_panel(gui), strongest, curve)


def disable_all(panels: Panels) -> None:
    """Every control read-only (a follower watches the presenter's kitchen and changes nothing)."""
    for folder in (panels.kitchen, panels.attack, panels.compare, panels.replay, panels.bat, panels.gallery,
                   panels.strongest, panels.curve):
        for handle in vars(folder).values():
            if isinstance(handle, viser.GuiButtonGroupHandle):
                handle.visible = False  # viser cannot disable a button group
            elif hasattr(handle, "disabled"):
                handle.disabled = True


def disable_storing(panels: Panels) -> None:
    """The controls that start a job or store something, disabled (read-only demo mode: a viewer explores their
    own kitchen, the presenter keeps the rest)."""
    for handle in (panels.bat.recipe, panels.bat.steps, panels.bat.start, panels.gallery.name, panels.gallery.save):
        handle.disabled = True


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
    panels.attack.value.value = state.heat_value
    panels.kitchen.mode_label.content = f"Click mode: **{state.mode}**"
    panels.kitchen.undo.disabled = not state.history
    panels.replay.speed.value = state.speed


def show_status(status: viser.GuiMarkdownHandle, state: Workspace) -> None:
    """Layout, agent, partner; the units placed against the budget (or the game replayed); the last refusal in red.
    Always three lines."""
    partner = f" with partner **{state.partner_id}**" if state.partner_id else ""
    units, budget = state.units, state.service.settings.budget
    second = (f"units **{len(units)} / {budget}**: {describe_units(units)}" if state.replay is None else
              f"replaying **{', '.join(state.replay.games)}** (your units: {describe_units(units)})")
    third = f"<span style='color:#c00'>{state.message}</span>" if state.message else "&nbsp;"
    status.content = f"**{state.layout_name}**, agent **{state.agent_id or 'none'}**{partner}  \n{second}  \n{third}"


def show_task(panels: Panels, state: Workspace) -> None:
    """The long work under way: what, which stage of how many, time so far and the estimate of what is left."""
    task = state.task
    if task is None:  # the line and the bar stay, so nothing below them moves when work starts or ends
        panels.task.content = "no work under way  \n&nbsp;"
        panels.task_bar.value = 0.0
        return
    public = task.public()
    left = ("no estimate yet (the first run on this kitchen)" if public["estimate_left_s"] is None
            else f"about {public['estimate_left_s']:.0f} s left")
    detail = f" ({public['detail']})" if public["detail"] else ""
    panels.task.content = (f"**working ({public['stage']}/{public['stages']})**: {public['what']}{detail}  \n"
                           f"{public['elapsed_s']:.0f} s so far, {left}")
    done = (public["stage"] - 1) / public["stages"]
    if task.fraction is not None:  # the work says how far it is
        done += task.fraction / public["stages"]
    elif task.estimate_s:
        done += min(1.0, public["elapsed_s"] / task.estimate_s) / public["stages"]
    panels.task_bar.value = 100.0 * min(done, 0.99)


def show_heatmap(panel: AttackPanel, state: Workspace) -> None:
    """The heatmap's value (J, J_exact or true drop) per cell for the overlay's unit kind (onion while the overlay
    is off), every known value on hover, and the Spearman correlations between the values below it; hidden before
    an attack."""
    attack = state.heat_attack()
    panel.heatmap.visible = attack is not None
    if attack is None:
        panel.agreement.content = ""
        return
    kind = state.heat_kind if state.heat_kind != "off" else "onion"
    figure = heatmap_figure(state.layout, attack, kinds=[kind], value=state.heat_value, compact=True)
    figure.update_layout(width=None, height=280, title=None, margin={"l": 10, "r": 10, "t": 30, "b": 10},
                         hoverlabel={"align": "left", "font": {"size": 11}})
    panel.heatmap.figure = figure
    panel.agreement.content = agreement_text(value_agreement(attack), len(attack["units"]))


def agreement_text(agreement: dict[str, float | None], units: int) -> str:
    """The rank agreement of the heatmap's values as one markdown line (a value not computed yet: "-")."""
    pairs = ", ".join(f"{pair} **{'-' if rho is None else format(rho, '.2f')}**" for pair, rho in agreement.items())
    return f"Spearman over the {units} units: {pairs}"


def show_strongest(panel: StrongestPanel, state: Workspace) -> None:
    """The strongest attack's state for the full budget, or how to get it."""
    found = state.strongest
    if found is None:
        panel.text.content = ("Cheap scores propose units, real games decide (seconds, then cached). Compare plays "
                              "yours, the paper's attack and this one side by side.")
    elif not found["top_states"]:
        panel.text.content = f"the strongest attack found no state: {found.get('no_state', '')}"
    else:
        panel.text.content = (f"strongest state of **{found['budget']}** units against **{found['agent']}**: "
                              f"{describe_units(found['top_states'][0]['units'])} ({found['seconds']:.0f} s)")


def show_budget_curve(panel: CurvePanel, state: Workspace) -> None:
    """Score against epsilon for each attack method (one line each, s.e. bars, the paper's epsilon marked)."""
    curve = state.budget_curve
    panel.figure.visible = curve is not None
    if curve is None:
        panel.text.content = ("Each attack's score at budgets 0-5 (32 games x 400 steps per state; the ranked "
                              "methods' strongest state, 10 random states); the units are scored once.")
        return
    seconds = curve["seconds"].get("total", 0.0)
    config = curve["config"]
    panel.text.content = (f"**{curve['agent']}**: {config['eval_games']} games x {config['eval_steps']} steps per "
                          f"state, mean ± s.e. ({'cached' if curve.get('cached') else f'{seconds:.0f} s'})")
    panel.figure.figure = panel_curve_figure(curve)


def panel_curve_figure(curve: dict[str, Any]) -> go.Figure:
    """The budget curve drawn for the panel's width: short titles, the legend under the plot."""
    figure = budget_curve_figure(curve)
    figure.update_layout(
        width=None, height=390, title=None, margin={"l": 10, "r": 10, "t": 24, "b": 10},
        xaxis={"title": {"text": "budget epsilon (units placed)", "font": {"size": 11}}},
        yaxis={"title": {"text": "team score", "font": {"size": 11}}, "automargin": True},
        legend={"orientation": "h", "x": 0, "yref": "container", "y": 0, "yanchor": "bottom", "font": {"size": 10},
                "entrywidth": 0.5, "entrywidthmode": "fraction"})
    figure.update_annotations(font={"size": 10}, text=f"paper: ε = {curve['paper_budget']}")
    return figure


def show_replay_choices(panel: ReplayPanel, comparison: dict[str, dict[str, Any]]) -> None:
    """The replay's game choices: side by side, then each game of the comparison shown (the strongest attack's
    too when it was compared)."""
    choices = (SIDE_BY_SIDE, *comparison) if comparison else REPLAY_CHOICES
    if tuple(panel.game.options) != choices:
        panel.game.options = choices


def show_comparison(panel: ComparePanel, comparison: dict[str, dict[str, Any]]) -> None:
    """Bars of the clean, the user's and the attack's score (mean +- s.e.), their units on hover."""
    panel.bars.visible = bool(comparison)
    if not comparison:
        return
    names = list(comparison)
    figure = go.Figure(go.Bar(
        x=names, y=[comparison[n]["mean"] for n in names],
        error_y={"type": "data", "array": [comparison[n]["se"] for n in names]},
        marker_color=[game_colour(n, i) for i, n in enumerate(names)],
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
    """The replay's slider and each game's score so far at the step shown."""
    replay = state.replay
    panel.close.visible = replay is not None
    panel.time.disabled = replay is None
    if replay is None:
        panel.score.content = "no replay loaded (run a comparison, or pick a game in the gallery)"
        return
    panel.time.max = max(replay.length - 1, 1)
    panel.time.value = replay.t
    scores = ", ".join(f"{name} **{frames[min(replay.t, len(frames) - 1)]['score_so_far']}**"
                       for name, frames in replay.games.items())
    panel.score.content = f"step {replay.t} / {replay.length - 1}: {scores}  \n{replay.label}"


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
