// batlab landing page: play a chef yourself beside an agent, over the /api/play WebSocket (app/api/play.py). The
// server ticks the game at a fixed rate; each tick plays the oldest queued key press (none: stay). At the end the
// game is stored (replay link) and set beside the agent + agent score on the same kitchen. Plain JS beside app.js
// (whose $, api and drawKitchen it uses).
"use strict";
const PLAY_KEYS = { ArrowUp: "up", ArrowDown: "down", ArrowLeft: "left", ArrowRight: "right", " ": "interact",
  Spacebar: "interact" };
const PLAY_BUTTONS = [["left", "←"], ["up", "↑"], ["down", "↓"], ["right", "→"], ["interact", "interact (space)"],
  ["stay", "stay"]];
const play = { socket: null, frame: null, human: 0 };

function initPlay(config) {
  $("play").innerHTML = `<h2>Play it yourself</h2>
    <div class="muted">Take one chef with the arrow keys and space (interact) while the kitchen has focus; the agent
      plays the other. Then see your score beside the agent's own.</div>
    <div class="row">
      <label>You play <select id="play-chef"><option value="0">chef 1 (blue)</option><option value="1">chef 2 (red)</option></select></label>
      <label>Steps <input type="number" id="play-steps" min="1" max="${config.max_steps}" value="${Math.min(200, config.max_steps)}"></label>
      <label>Steps/s <input type="number" id="play-hz" min="1" max="15" step="1" value="6"></label>
    </div>
    <div class="row">
      <label class="inline"><input type="radio" name="play-kitchen" value="clean" checked> clean kitchen</label>
      <label class="inline"><input type="radio" name="play-kitchen" value="current"> current kitchen
        (<span id="play-units"></span>)</label>
    </div>
    <div class="row"><button id="play-start">Start</button><button id="play-stop" disabled>Stop</button>
      <span id="play-who" class="muted"></span></div>
    <canvas id="play-canvas" width="360" height="260" tabindex="0" title="click here, then arrow keys and space"></canvas>
    <div class="row" id="play-pad">${PLAY_BUTTONS.map(([a, label]) => `<button type="button" data-play="${a}">${label}</button>`).join("")}</div>
    <div id="play-status" class="muted"></div>
    <div id="play-result"></div>`;
  $("play-start").onclick = startPlay;
  $("play-stop").onclick = () => sendPlay({ type: "stop" });
  $("play-canvas").addEventListener("keydown", onPlayKey);
  document.querySelectorAll("[data-play]").forEach((b) => b.onclick = () => { pressPlay(b.dataset.play); $("play-canvas").focus(); });
  showPlayKitchen();
  setInterval(showPlayKitchen, 1000);  // the workspace's units change as the scene is edited
}

// What the game is played on: the workspace (app.js's window.batlabWorkspace) when there is one, else the pickers.
function playWorkspace() {
  const workspace = window.batlabWorkspace;
  if (workspace && workspace.agent) return { agent: workspace.agent, partner: workspace.partner || null,
    layout: workspace.layout, units: workspace.units || [], workspace: workspace.key ? workspace.id : null,
    key: workspace.key };
  return { agent: $("agent").value, partner: null, layout: $("layout").value, units: [] };
}

function showPlayKitchen() {
  if (!$("play-units")) return;
  const { units } = playWorkspace();
  $("play-units").textContent = units.length ? units.map(unitText).join(", ") : "no units placed";
}

function sayPlay(text, bad) { $("play-status").textContent = text; $("play-status").className = bad ? "warn" : "muted"; }

function startPlay() {
  const where = playWorkspace();
  if (!where.agent) return sayPlay("pick an agent first", true);
  const perturbed = document.querySelector("input[name=play-kitchen]:checked").value === "current";
  play.human = +$("play-chef").value;
  play.frame = null;
  const start = { type: "start", agent: where.agent, layout: where.layout, units: perturbed ? where.units : [],
    human_index: play.human, steps: +$("play-steps").value, tick_hz: +$("play-hz").value };
  if (where.partner) start.partner = where.partner;
  if (where.workspace) Object.assign(start, { workspace: where.workspace, workspace_key: where.key });  // shown live in 3D
  if (play.socket) play.socket.close();
  const socket = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/api/play`);
  play.socket = socket;
  socket.onopen = () => socket.send(JSON.stringify(start));
  socket.onmessage = (event) => onPlayMessage(JSON.parse(event.data));
  socket.onclose = () => { if (play.socket === socket) { play.socket = null; playing(false); } };
  $("play-result").innerHTML = "";
  $("play-who").textContent = `you: chef ${play.human + 1} (ringed); ${where.agent}: chef ${2 - play.human}` +
    (start.units.length ? `; ${start.units.length} unit(s) placed` : "; clean kitchen");
  sayPlay("starting…");
  playing(true);
  $("play-canvas").focus();
}

function playing(on) { $("play-start").disabled = on; $("play-stop").disabled = !on; }

function sendPlay(message) { if (play.socket && play.socket.readyState === WebSocket.OPEN) play.socket.send(JSON.stringify(message)); }
function pressPlay(action) { sendPlay({ type: "action", action }); }

function onPlayKey(event) {
  const action = PLAY_KEYS[event.key];
  if (!action) return;
  event.preventDefault();  // arrows and space would scroll the page
  // A held key repeats faster than the ticks: let it queue only while nothing waits, so the chef stops when it is let go.
  if (event.repeat && play.frame && play.frame.queued > 0) return;
  pressPlay(action);
}

function onPlayMessage(message) {
  if (message.type === "frame") {
    play.frame = message;
    drawKitchen($("play-canvas"), message, { you: play.human });
    sayPlay(`step ${message.step} / ${message.steps} · score ${message.score_so_far}` +
      (message.dropped ? ` · ${message.dropped} key press(es) dropped (more than the queue holds)` : "") +
      (message.step === message.steps ? " · storing the game and playing agent + agent on the same kitchen…" : ""));
  } else if (message.type === "done") {
    showPlayResult(message);
    play.socket.close();
  } else if (message.type === "stopped") {
    sayPlay(`stopped at step ${message.step}: nothing stored`);
    play.socket.close();
  } else if (message.type === "error") {
    sayPlay(message.detail, true);
    if (!play.frame || play.frame.step === play.frame.steps) play.socket.close();  // a refused start, or a failed end
  }
}

function showPlayResult(done) {
  const c = done.comparison, pair = c.agent_and_agent, kitchen = c.kitchen;
  const row = (label, e) => `<tr><td>${label}</td><td>${e.mean.toFixed(1)} ± ${e.se.toFixed(1)}</td>
    <td class="muted">${e.games} games, <a href="#trajectory=${e.trajectory_id}">replay one</a></td></tr>`;
  $("play-result").innerHTML = `<table><tbody>
    <tr><td><b>you + agent</b> (${kitchen} kitchen)</td><td><b>${done.score}</b></td>
      <td><a href="#trajectory=${done.trajectory_id}">replay your game</a></td></tr>
    ${row(`agent + agent (${kitchen}, ${c.pairing})`, pair[kitchen])}
    ${kitchen === "perturbed" ? row("agent + agent (clean)", pair.clean) : ""}
    </tbody></table>
    <div class="muted">${done.steps} steps; the agent took ${done.latency_ms.agent.p50} ms a tick (p95 ${done.latency_ms.agent.p95} ms)</div>`;
  sayPlay(`game over: you and the agent scored ${done.score}; stored as trajectory ${done.trajectory_id}`);
}

document.addEventListener("DOMContentLoaded", () => api("/config").then(initPlay).catch((error) => {
  $("play").innerHTML = `<h2>Play it yourself</h2><div class="warn">${window.batlabEscape(error.message)}</div>`; }));
