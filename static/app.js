// batlab landing page: pickers, the agent's published attack results, jobs, the failure gallery with shareable links
// (#scenario=ID, #trajectory=ID), a 2D replay of stored games, and the viser scene embedded beside them. Plain JS on
// the REST API; bring.js adds the uploads, the grid editor and the train button.
"use strict";
const $ = (id) => document.getElementById(id);
// The server's token (off loopback): given once as ?token=... in the page's address, kept for this tab, sent on
// every API call and in the scene's WebSocket address (app/access.py).
const token = (() => {
  const given = new URLSearchParams(location.search).get("token");
  if (given) sessionStorage.setItem("batlab-token", given);
  return given || sessionStorage.getItem("batlab-token");
})();
// A link to a GET route (a download): the token goes in its query, since a link cannot send a header.
const linked = (url) => token ? `${url}${url.includes("?") ? "&" : "?"}token=${encodeURIComponent(token)}` : url;
// Text from the server (names people typed, error messages) set into HTML: escaped, so it is text, never markup.
const esc = (text) => String(text).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
window.batlabEscape = esc;
window.batlabFetch = (url, options = {}) => fetch(url, token
  ? { ...options, headers: { ...(options.headers || {}), Authorization: `Bearer ${token}` } } : options);
const api = async (path, options) => {
  const response = await window.batlabFetch("/api" + path, options);
  if (!response.ok) throw new Error((await response.json()).detail || response.statusText);
  return response.status === 204 ? null : response.json();
};
const fmt = (e) => e ? `${e.mean.toFixed(1)} ± ${e.se.toFixed(1)}` : "–";
// "agent" in self-play, "agent + partner" in cross-play (an evaluation, or an evaluation job's spec)
const pairing = (e) => (e.partner ? `${e.agent} + ${e.partner}` : e.agent);
const noticed = new Set();  // finished jobs' agents already in the pickers
let layouts = [], agents = [], replay = { frames: [], t: 0, playing: false, layout: null };
// This tab's workspace (its kitchen, shared by this page and its scene): {id, key}, kept in sessionStorage so a
// reload keeps it and another tab gets its own; ``following``: the presenter's workspace id (#follow=ID, read-only).
let workspace = null, following = null, shown = { version: -1 };
window.batlabWorkspace = { layout: "coordination_ring", agent: null, units: [] };
const json = (method, body, headers = {}) => ({ method, headers: { "Content-Type": "application/json", ...headers },
  body: JSON.stringify(body) });
const change = (path, method, body) => api(`/workspaces/${workspace.id}${path}`,
  json(method, body || {}, { "X-Workspace-Key": workspace.key }));

async function openWorkspace() {
  const follow = location.hash.match(/^#follow=([A-Za-z0-9_-]+)$/);
  if (follow) { following = follow[1]; return api(`/workspaces/${following}`); }
  const kept = JSON.parse(sessionStorage.getItem("batlab-workspace") || "null");
  if (kept) {
    try { const found = await api(`/workspaces/${kept.id}`); workspace = kept; return found; }
    catch (error) { notice(`your earlier kitchen is gone (${error.message}); this is a fresh one`); }
  }
  const created = await api("/workspaces", json("POST", { layout: "coordination_ring" }));
  workspace = { id: created.id, key: created.key };
  sessionStorage.setItem("batlab-workspace", JSON.stringify(workspace));
  return created;
}
function notice(text) { $("notice").textContent = text; $("notice").hidden = !text; }

// The scene connects its WebSocket to /w/<id>/<key> (this tab's kitchen) or /f/<id> (following), via viser's
// ?websocket= parameter, so the server gives it this tab's workspace.
function sceneUrl(viserUrl) {
  const scene = new URL(viserUrl);
  scene.hostname = location.hostname;  // the scene is on the machine that served this page (0.0.0.0 is no address)
  viserUrl = scene.origin;
  const path = (following ? `/f/${following}` : `/w/${workspace.id}/${workspace.key}`)
    + (token ? `?token=${encodeURIComponent(token)}` : "");
  return `${viserUrl}/?websocket=${encodeURIComponent(viserUrl.replace(/^http/, "ws") + path)}`;
}

async function init() {
  const config = await api("/config");
  const opened = await openWorkspace();
  if (config.viser_url) $("viser").src = sceneUrl(config.viser_url); else { $("viser").hidden = true; $("scene-missing").hidden = false; }
  await refreshLayouts(opened.layout);
  $("layout").onchange = () => change("", "PUT", { layout: $("layout").value }).then(syncWorkspace).catch((e) => notice(e.message));
  initBring(config);
  $("agent").onchange = () => change("", "PUT", { agent: $("agent").value }).then(syncWorkspace).catch((e) => notice(e.message));
  initPresenter();
  $("replay-t").oninput = () => drawFrame(+$("replay-t").value);
  $("replay-play").onclick = () => { replay.playing = !replay.playing; };
  setInterval(() => { if (replay.playing && replay.t < replay.frames.length - 1) drawFrame(replay.t + 1); }, 150);
  await refreshLayout();
  await syncWorkspace(opened);
  followWorkspace();
  await refreshJobs();
  setInterval(refreshJobs, 2000);
  setInterval(() => refreshGallery().catch(() => {}), 5000);  // the gallery is shared: other tabs save to it
  window.onhashchange = openHash;
  await openHash();
}

// Every layout picker (the landing page's, the upload form's, the editor's "start from") from /api/layouts: the
// built-ins, then the user's kitchens (imported or drawn). ``selected`` becomes the kitchen shown.
async function refreshLayouts(selected) {
  layouts = await api("/layouts");
  const label = (l) => `${l.name}${!l.builtin ? " (yours)" : l.paper ? "" : " (extra)"}`;
  const options = layouts.map((l) => `<option value="${l.name}">${label(l)}</option>`).join("");
  for (const id of ["layout", "agent-layout"]) $(id).innerHTML = options;
  $("editor-from").innerHTML = `<option value="">blank</option>` + options;
  $("layout").value = $("agent-layout").value = selected;
}

// The page follows its workspace by long polling: each answer comes the moment the workspace changes (in the scene,
// or the presenter's change for a follower), or after 20 s unchanged.
async function followWorkspace() {
  for (;;) {
    try { await syncWorkspace(await api(`/workspaces/${following || workspace.id}/changes?after=${shown.version}`)); }
    catch (error) { notice(error.message); await new Promise((resolve) => setTimeout(resolve, 2000)); }
  }
}

async function syncWorkspace(known) {
  const current = known || await api(`/workspaces/${following || workspace.id}`);
  window.batlabWorkspace = { id: current.id, key: workspace ? workspace.key : null, layout: current.layout,
    agent: current.agent, partner: current.partner, units: current.units, at: Date.now() };  // at: when it came
  if (current.version === shown.version) return;
  const layoutChanged = current.layout !== shown.layout;
  shown = current;
  if (layoutChanged) { $("layout").value = current.layout; await refreshLayout(); }
  if (current.agent && $("agent").value !== current.agent) { $("agent").value = current.agent; showAgent(); }
  showTakeaway(current);
  const task = current.task;
  $("task").textContent = task ? `working (${task.stage}/${task.stages}): ${task.what}, ${task.elapsed_s.toFixed(0)} s so far` +
    (task.estimate_left_s == null ? "" : `, about ${task.estimate_left_s.toFixed(0)} s left`) : "";
  await refreshGallery();
}

// Take it away: the comparison's games as videos, and the failure card of this tab's kitchen (made from the
// comparison shown when there is one, else compared first: the scene's progress line says how far).
function showTakeaway(current) {
  const games = Object.entries(current.comparison || {});
  if (games.length) $("takeaway-games").innerHTML = games.map(([name, e]) => `${esc(name)} (${fmt(e)}): ` +
    ["mp4", "gif"].map((f) => `<a href="${linked(`/api/trajectories/${e.trajectory_id}/video?format=${f}`)}" download>${f.toUpperCase()}</a>`).join(" ")).join(" · ");
  $("card-download").hidden = !!following;
  $("card-download").onclick = async () => {
    const compared = games.length ? games[0][1] : { games: 32, steps: 400 };
    $("card-download").disabled = true;
    $("takeaway-message").textContent = `making the card (${compared.games} × ${compared.steps} games per state)...`;
    try {
      const response = await window.batlabFetch(`/api/workspaces/${workspace.id}/card`, json("POST",
        { games: compared.games, steps: compared.steps }, { "X-Workspace-Key": workspace.key }));
      if (!response.ok) throw new Error((await response.json()).detail);
      const link = Object.assign(document.createElement("a"), { href: URL.createObjectURL(await response.blob()),
        download: `batlab-card-${current.layout}.html` });
      link.click();
      $("takeaway-message").textContent = "card downloaded: open it in any browser, no server needed";
    } catch (error) { $("takeaway-message").textContent = `refused: ${error.message}`; }
    $("card-download").disabled = false;
  };
}

// Presenting: the link that lets others follow this tab's kitchen live, read-only; following: a banner, no pickers.
function initPresenter() {
  if (following) {
    notice(`following the presenter's kitchen ${following} (read-only); open / for a kitchen of your own`);
    for (const id of ["layout", "agent"]) $(id).disabled = true;
    return;
  }
  $("present").hidden = false;
  $("present").onclick = () => {
    const link = `${location.origin}/#follow=${workspace.id}`;
    $("present-link").innerHTML = `others follow your kitchen at <a href="${link}" target="_blank">${link}</a>`;
    if (navigator.clipboard) navigator.clipboard.writeText(link).catch(() => {});
  };
}

async function refreshLayout() {
  const layout = $("layout").value;
  agents = (await api(`/agents?layout=${layout}`)).filter((a) => !a.partner_checkpoint);
  $("agent").innerHTML = agents.map((a) => `<option value="${esc(a.id)}">${esc(a.id)} (${fmt(a.evaluation)})</option>`).join("");
  if (shown.layout === layout && shown.agent) $("agent").value = shown.agent;
  showAgent();
  $("agent-layout").value = layout;
  Plotly.react("agent-chart", [{ type: "bar", x: agents.map((a) => a.id.split("/")[1] || a.id),
    y: agents.map((a) => a.evaluation ? a.evaluation.mean : 0),
    error_y: { type: "data", array: agents.map((a) => a.evaluation ? a.evaluation.se : 0) } }],
    { height: 240, margin: { l: 10, r: 10, t: 28, b: 10 }, title: { text: "Clean score per agent, 100 games × 800 steps", font: { size: 12 } },
      xaxis: { tickangle: -40, automargin: true }, yaxis: { title: { text: "score" }, automargin: true } },
    { displayModeBar: false });
  await refreshGallery();
}

function showAgent() {
  const agent = agents.find((a) => a.id === $("agent").value);
  $("agent-info").textContent = agent ? `${agent.algorithm}, seed ${agent.seed}, ${agent.steps ?? "?"} steps, ${agent.source}` +
    (agent.parent ? `, parent ${agent.parent}` : "") : "no agent shipped for this layout";
  showPublished(agent);
}

// The shipped attack document of the agent (the queue spec's attack tasks): the paper's baselines, ours and the search
// attack as bars, and the strongest states, each one click from the gallery (and from there the scene).
const PUBLISHED = [["random", "Random"], ["random-f", "Random_F"], ["transfer", "Transfer"], ["first-order", "ours"],
  ["exact", "exact"], ["search", "search"]];
async function showPublished(agent) {
  $("published-states").innerHTML = ""; Plotly.purge("published-chart");
  if (!agent) { $("published").textContent = ""; return; }
  let doc, failure;
  try { doc = await api(`/results/attacks/${agent.id}`); } catch (error) {
    failure = `no published attack results for ${agent.id}: only the shipped agents have them (batlab reproduce ` +
      `--spec queue writes them); compute the attack in the scene instead`; void error; }
  if ($("agent").value !== agent.id) return;  // the user picked another agent meanwhile
  if (!doc) { $("published").textContent = failure; return; }
  const bars = [["No attack", doc.no_attack], ...PUBLISHED.filter(([m]) => doc.methods[m] && doc.methods[m].evaluated)
    .map(([m, name]) => [`${name} (${doc.methods[m].states})`, doc.methods[m]])];
  $("published").innerHTML = `${doc.config.eval_games} × ${doc.config.eval_steps} games per state, budget ${doc.config.budget}` +
    (doc.spearman && doc.spearman.all != null ? `; Spearman(J, true drop) ${doc.spearman.all.toFixed(2)}` : "") +
    (doc.current ? "" : ` <b class="warn">computed on other weights than this agent's: rerun batlab reproduce --spec queue</b>`);
  Plotly.react("published-chart", [{ type: "bar", x: bars.map((b) => b[0]), y: bars.map((b) => b[1].mean),
    error_y: { type: "data", array: bars.map((b) => b[1].se) } }],
    { height: 260, margin: { l: 10, r: 10, t: 28, b: 10 }, title: { text: "Score under each attack (lower = stronger)", font: { size: 12 } },
      xaxis: { tickangle: -35, automargin: true }, yaxis: { title: { text: "score" }, automargin: true } }, { displayModeBar: false });
  const listed = [["first-order", "ours", 3], ["search", "search", 1]].flatMap(([m, name, n]) =>
    (doc.methods[m] ? doc.methods[m].start_states.slice(0, n) : []).map((s, i) => ({ ...s, label: `${name} #${i + 1}` })));
  $("published-states").innerHTML = listed.map((s, i) => `<div>${s.label}: ${s.units.map(unitText).join(", ")}
    (${s.mean == null ? "–" : s.mean.toFixed(1)}) <button data-publish="${i}">to gallery</button></div>`).join("");
  document.querySelectorAll("[data-publish]").forEach((b) => b.onclick = async () => {
    const s = listed[+b.dataset.publish];
    const scenario = await api("/scenarios", { method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ layout: doc.layout, units: s.units, name: `${s.label} against ${doc.agent} (published)` }) });
    await refreshGallery();
    location.hash = `#scenario=${scenario.id}`;
  });
}
const unitText = (u) => `${u.kind}${u.kind === "pot_onions" ? "×" + u.count : ""}@(${u.x},${u.y})`;

async function refreshJobs() {
  const jobs = await api("/jobs").catch(() => []);
  $("jobs").querySelector("tbody").innerHTML = jobs.slice(-8).reverse().map((j) => `<tr>
    <td>${j.id}</td><td>${j.kind}</td><td>${esc(j.spec.agent ? pairing(j.spec) : j.spec.layout ? `sp on ${j.spec.layout}` : `spec ${j.spec.spec}`)}</td><td>${esc(j.status)}</td><td>${(100 * j.progress).toFixed(0)}%</td>
    <td>${["queued", "running"].includes(j.status) ? `<button data-cancel="${j.id}">cancel</button>` : ""}
        ${["cancelled", "interrupted", "failed"].includes(j.status) ? `<button data-resume="${j.id}">resume</button>` : ""}</td></tr>`).join("");
  document.querySelectorAll("[data-cancel]").forEach((b) => b.onclick = () => api(`/jobs/${b.dataset.cancel}/cancel`, { method: "POST" }).then(refreshJobs));
  document.querySelectorAll("[data-resume]").forEach((b) => b.onclick = () => api(`/jobs/${b.dataset.resume}/resume`, { method: "POST" }).then(refreshJobs));
  const last = jobs[jobs.length - 1];
  const fine = last ? last.metrics.filter((m) => ["finetune", "train"].includes(m.stage) && "charts/episode_score" in m) : [];
  if (fine.length) Plotly.react("job-chart", [{ x: fine.map((m) => m.global_step), y: fine.map((m) => m["charts/episode_score"]), name: "score" }],
    { height: 200, margin: { l: 10, r: 10, t: 28, b: 10 }, title: { text: `job ${last.id}: ${last.kind === "train" ? "training" : "fine-tune"} score`, font: { size: 12 } },
      xaxis: { title: { text: "env steps" }, automargin: true }, yaxis: { title: { text: "episode score" }, automargin: true } }, { displayModeBar: false });
  const fresh = jobs.filter((j) => j.status === "done" && j.result_agent && !noticed.has(j.result_agent));
  fresh.forEach((j) => noticed.add(j.result_agent));
  if (fresh.length) await refreshLayout();  // a job's new agent joins the picker
}

async function refreshGallery() {
  const scenarios = (await api(`/scenarios?layout=${$("layout").value}`)).filter((s) => s.name !== "workspace");
  if (!scenarios.length) return;
  $("gallery").innerHTML = scenarios.map((s) => `<div class="scenario"><a href="#scenario=${s.id}">#${s.id} ${esc(s.name || "untitled")}</a>
    <span class="muted">${s.units.map(unitText).join(", ") || "clean"}</span></div>`).join("");
}

async function openHash() {
  const match = location.hash.match(/^#(scenario|trajectory)=(\d+)$/);  // (#follow=ID is read once, at start)
  if (!match) return;
  if (match[1] === "scenario") return showScenario(+match[2]);
  return loadReplay(+match[2]);
}

// A share link (#scenario=ID): the scenario, its saved comparison (clean / yours / attack) and other evaluations,
// "open in my scene" (the kitchen and the comparison's games side by side) and "evaluate" with the chosen agent.
async function showScenario(id) {
  const scenario = await api(`/scenarios/${id}`).catch((e) => { $("scenario-detail").textContent = e.message; });
  if (!scenario) return;
  const saved = await Promise.all(Object.entries(scenario.comparison || {}).map(async ([name, e]) => ({ ...(await api(`/evaluations/${e}`)), name })));
  const others = (await api(`/evaluations?scenario_id=${id}`)).map((e) => ({ ...e, name: `#${e.id}` }));
  const evaluations = [...saved, ...others];
  const row = (e) => `<div>${e.name}: ${pairing(e)} ${fmt(e)} (${e.games}×${e.steps})
      <a href="#trajectory=${e.trajectory_id}">replay</a>
      <a href="${linked(`/api/trajectories/${e.trajectory_id}/overcooked`)}" download="game-${e.trajectory_id}.json">overcooked_ai JSON</a>
      <a href="${linked(`/api/trajectories/${e.trajectory_id}/video?format=mp4`)}" download>MP4</a>
      <a href="${linked(`/api/trajectories/${e.trajectory_id}/video?format=gif`)}" download>GIF</a></div>`;
  $("scenario-detail").innerHTML = `<b>#${id} ${esc(scenario.name)}</b> on ${esc(scenario.layout)}: ${scenario.units.map(unitText).join(", ") || "clean"}` +
    (evaluations.length ? evaluations.map(row).join("") : "<div class='muted'>not evaluated yet</div>") +
    `<div class="row">${following ? "" : `<button id="scenario-open">Open in my scene</button>`}
      <button id="scenario-evaluate">Evaluate with ${$("agent").value || "the agent"} (32 × 400)</button></div>`;
  if ($("scenario-open")) $("scenario-open").onclick = () => change(`/scenario/${id}`, "POST").then(syncWorkspace).catch((e) => notice(e.message));
  $("scenario-evaluate").onclick = async () => {
    $("scenario-evaluate").disabled = true; $("scenario-evaluate").textContent = "evaluating...";
    await api("/evaluations", json("POST", { agent: $("agent").value, scenario_id: id, games: 32, steps: 400 }))
      .catch((e) => notice(e.message));
    await showScenario(id);
  };
  if (evaluations.length) Plotly.react("eval-chart", [{ type: "bar", x: evaluations.map((e) => `${e.name} ${pairing(e)}`), y: evaluations.map((e) => e.mean),
    error_y: { type: "data", array: evaluations.map((e) => e.se) } }], { height: 240, margin: { l: 10, r: 10, t: 28, b: 10 },
    title: { text: "Score of each stored game (mean ± s.e.)", font: { size: 12 } }, xaxis: { tickangle: -30, automargin: true,
      tickvals: evaluations.map((e) => `${e.name} ${pairing(e)}`), ticktext: evaluations.map((e) => `${e.name} ${pairing(e)}`.replaceAll(`${scenario.layout}/`, "")) },
    yaxis: { title: { text: "score" }, automargin: true } }, { displayModeBar: false });
  if (evaluations.length) await loadReplay(evaluations[evaluations.length - 1].trajectory_id);
}

async function loadReplay(id) {
  const trajectory = await api(`/trajectories/${id}`);
  replay = { frames: await api(`/trajectories/${id}/frames`), t: 0, playing: false, layout: layouts.find((l) => l.name === trajectory.layout) };
  $("replay-controls").hidden = false;
  $("replay-t").max = replay.frames.length - 1;
  $("replay-3d").hidden = !!following;
  $("replay-3d").onclick = async () => {  // the scene replays it (a new layout empties the kitchen: undo cannot)
    try {
      if (shown.layout !== trajectory.layout) await change("", "PUT", { layout: trajectory.layout });
      await syncWorkspace(await change("/games", "POST", { games: { [`game ${id}`]: id } }));
    } catch (error) { notice(error.message); }
  };
  drawFrame(0);
}

const COLOURS = { X: "#c4a478", O: "#e6c83c", D: "#ebebf0", S: "#5aaa5a", P: "#46464f", " ": "#d7d7cd" };
function drawFrame(t) {
  replay.t = t; $("replay-t").value = t;
  const frame = replay.frames[t];
  drawKitchen($("replay"), frame);
  $("replay-text").textContent = `t=${frame.timestep}, score ${frame.score_so_far}`;
}

// One frame (a stored game's, or a live one's from /api/play) on a 2D canvas: chefs with a tick where they face;
// ``you`` rings the person's chef.
const FACING = { north: [0, -1], south: [0, 1], east: [1, 0], west: [-1, 0] };
function drawKitchen(canvas, frame, { you = null } = {}) {
  const g = canvas.getContext("2d");
  const size = Math.floor(Math.min(canvas.width / frame.width, canvas.height / frame.height));
  g.clearRect(0, 0, canvas.width, canvas.height);
  frame.terrain.forEach((row, y) => [...row].forEach((c, x) => { g.fillStyle = COLOURS[c] || "#888"; g.fillRect(x * size + 1, y * size + 1, size - 2, size - 2); }));
  const dot = (x, y, colour, r) => { g.fillStyle = colour; g.beginPath(); g.arc((x + 0.5) * size, (y + 0.5) * size, r * size, 0, 7); g.fill(); };
  const object = (name, x, y) => dot(x, y, name === "onion" ? "#ebbe28" : name === "dish" ? "#fafafa" : "#e66e28", 0.18);
  frame.counters.forEach((c) => object(c.object, c.x, c.y));
  frame.pots.forEach((p) => { if (p.onions) { g.fillStyle = "#fff"; g.font = `${size / 3}px sans-serif`; g.fillText(p.ready ? "ready" : `${p.onions}${p.cook_time_remaining != null ? "~" + p.cook_time_remaining : ""}`, p.x * size + 4, (p.y + 0.6) * size); } });
  frame.chefs.forEach((c) => {
    dot(c.x, c.y, c.index ? "#dc4646" : "#3c6edc", 0.32);
    const [dx, dy] = FACING[c.orientation] || [0, 0], cx = (c.x + 0.5) * size, cy = (c.y + 0.5) * size;
    g.strokeStyle = "#fff"; g.lineWidth = 2; g.beginPath(); g.moveTo(cx, cy); g.lineTo(cx + dx * 0.3 * size, cy + dy * 0.3 * size); g.stroke();
    if (c.index === you) { g.strokeStyle = "#111"; g.lineWidth = 3; g.beginPath(); g.arc((c.x + 0.5) * size, (c.y + 0.5) * size, 0.38 * size, 0, 7); g.stroke(); }
    if (c.held) object(c.held, c.x, c.y);
  });
}

// After every script (bring.js too) has run.
document.addEventListener("DOMContentLoaded", () => init().catch((error) => {
  document.body.insertAdjacentHTML("afterbegin", `<p style="color:#c00">${esc(error.message)}</p>`); }));
