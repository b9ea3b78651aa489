// "Your agent, your kitchen": upload an agent (ONNX, safetensors) or an overcooked_ai .layout file, draw a kitchen on
// a grid (checked as it is drawn: every problem listed), and train a self-play agent for the kitchen shown. Plain JS
// on the REST API, beside app.js (whose $, api, refreshLayouts and refreshLayout it uses).
"use strict";
const PALETTE = [["X", "counter"], ["O", "onion"], ["D", "dish"], ["P", "pot"], ["S", "serving"], ["1", "chef 1"],
  ["2", "chef 2"], [" ", "floor"]];
const CELL_COLOURS = { ...COLOURS, 1: "#3c6edc", 2: "#dc4646" };
const editor = { rows: [], brush: "X", painting: false, timer: null, checked: null };

function initBring(config) {
  $("train-steps").value = Math.min(4000000, config.max_train_steps);
  $("train-steps").max = config.max_train_steps;
  $("train-form").onsubmit = (event) => { event.preventDefault(); startTraining(); };
  $("agent-form").onsubmit = (event) => { event.preventDefault(); uploadAgent(); };
  $("layout-form").onsubmit = (event) => { event.preventDefault(); uploadLayout(); };
  $("trajectory-form").onsubmit = (event) => { event.preventDefault(); uploadTrajectory(); };
  $("editor-form").onsubmit = (event) => { event.preventDefault(); saveKitchen(); };
  $("palette").innerHTML = PALETTE.map(([s, name]) => `<button type="button" data-brush="${s}">
    <i style="background:${CELL_COLOURS[s]}"></i>${name}</button>`).join("");
  document.querySelectorAll("[data-brush]").forEach((b) => b.onclick = () => setBrush(b.dataset.brush));
  setBrush("X");
  $("editor-width").onchange = $("editor-height").onchange = () => resizeGrid(+$("editor-width").value, +$("editor-height").value);
  $("editor-from").onchange = () => startFrom($("editor-from").value);
  document.addEventListener("mouseup", () => { editor.painting = false; });
  startFrom("");
}

const say = (id, text, bad) => { $(id).textContent = text; $(id).className = bad ? "warn" : "muted"; };

async function startTraining() {
  const layout = $("layout").value;
  try {
    const job = await api("/jobs/train", { method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ layout, steps: +$("train-steps").value }) });
    say("train-message", `job ${job.id} queued: a self-play agent for ${layout} (it joins the pickers when done)`);
    await refreshJobs();
  } catch (error) { say("train-message", error.message, true); }
}

async function uploadAgent() {
  const form = new FormData($("agent-form"));
  if (!form.get("flatten")) form.set("flatten", "false");
  say("agent-message", "checking the agent on its kitchen…");
  try {
    const response = await window.batlabFetch("/api/agents/import", { method: "POST", body: form });
    const agent = await response.json();
    if (!response.ok) throw new Error(agent.detail || response.statusText);
    await showKitchen(agent.layout, agent.id);
    say("agent-message", `imported ${agent.id} (${agent.format}): it is in every agent picker`);
  } catch (error) { say("agent-message", `refused: ${error.message}`, true); }
}

async function uploadLayout() {
  const file = $("layout-file").files[0];
  try {
    const kitchen = await api("/layouts/import", { method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ text: await file.text(), filename: file.name, name: $("layout-name").value || null }) });
    await showKitchen(kitchen.name);
    say("layout-message", `imported ${kitchen.name} (${kitchen.width}×${kitchen.height}): it is in every kitchen picker`);
  } catch (error) { say("layout-message", `refused: ${error.message}`, true); }
}

async function uploadTrajectory() {
  const file = $("trajectory-file").files[0];
  try {
    const game = await api("/trajectories/import", { method: "POST", headers: { "Content-Type": "application/json" },
      body: await file.text() });
    location.hash = `trajectory=${game.id}`;
    say("trajectory-message", `stored as game ${game.id} (${game.layout}, ${game.steps} steps): replaying it`);
  } catch (error) { say("trajectory-message", `refused: ${error.message}`, true); }
}

// Show kitchen ``layout`` (new in the pickers) and, when given, select ``agent`` in the agent picker.
async function showKitchen(layout, agent) {
  await refreshLayouts(layout);
  await refreshLayout();
  if (agent) { $("agent").value = agent; showAgent(); }
}

// ------------------------------------------------------------------ the grid editor

function setBrush(symbol) {
  editor.brush = symbol;
  document.querySelectorAll("[data-brush]").forEach((b) => b.classList.toggle("active", b.dataset.brush === symbol));
}

function startFrom(name) {
  const layout = layouts.find((l) => l.name === name);
  const width = layout ? layout.width : +$("editor-width").value, height = layout ? layout.height : +$("editor-height").value;
  editor.rows = layout ? layout.rows.map((r) => [...r]) : Array.from({ length: height }, (_, y) =>
    Array.from({ length: width }, (_, x) => (x === 0 || y === 0 || x === width - 1 || y === height - 1 ? "X" : " ")));
  $("editor-width").value = width; $("editor-height").value = height;
  drawGrid();
}

function resizeGrid(width, height) {
  width = Math.max(3, Math.min(20, width)); height = Math.max(3, Math.min(20, height));
  editor.rows = Array.from({ length: height }, (_, y) => Array.from({ length: width }, (_, x) =>
    (editor.rows[y] && editor.rows[y][x] !== undefined ? editor.rows[y][x] : "X")));
  drawGrid();
}

function paint(x, y) {
  if (editor.brush === "1" || editor.brush === "2")  // one start per chef: painting it elsewhere moves it
    editor.rows.forEach((row, cy) => row.forEach((s, cx) => { if (s === editor.brush) { row[cx] = " "; showCell(cx, cy); } }));
  editor.rows[y][x] = editor.brush;
  showCell(x, y);
  checkSoon();
}

function showCell(x, y) {
  const cell = $("editor-grid").children[y * editor.rows[0].length + x], s = editor.rows[y][x];
  cell.style.background = CELL_COLOURS[s] || "#888";
  cell.textContent = "12ODPS".includes(s) ? s : "";
  cell.title = `row ${y}, column ${x}: ${(PALETTE.find(([p]) => p === s) || [s, s])[1]}`;
}

function drawGrid() {
  const width = editor.rows[0].length, size = Math.min(26, Math.floor(360 / width));
  $("editor-grid").style.gridTemplateColumns = `repeat(${width}, ${size}px)`;
  $("editor-grid").innerHTML = editor.rows.map((row, y) => row.map((_, x) =>
    `<div class="cell" data-x="${x}" data-y="${y}" style="width:${size}px;height:${size}px"></div>`).join("")).join("");
  document.querySelectorAll("#editor-grid .cell").forEach((cell) => {
    showCell(+cell.dataset.x, +cell.dataset.y);
    cell.onmousedown = (event) => { event.preventDefault(); editor.painting = true; paint(+cell.dataset.x, +cell.dataset.y); };
    cell.onmouseenter = () => { if (editor.painting) paint(+cell.dataset.x, +cell.dataset.y); };
  });
  checkSoon();
}

function checkSoon() {
  clearTimeout(editor.timer);
  editor.timer = setTimeout(validateGrid, 250);  // debounced: one check when the user pauses drawing
}

const gridRows = () => editor.rows.map((row) => row.join(""));

async function validateGrid() {
  const rows = gridRows();
  try {
    const result = await api("/layouts/validate", { method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ rows }) });
    if (gridRows().join("\n") !== rows.join("\n")) return;  // drawn on meanwhile: a newer check is coming
    editor.checked = result;
    $("editor-problems").innerHTML = result.ok ? `<li class="ok">a playable kitchen: every station reachable, soups deliverable</li>`
      : result.problems.map((p) => `<li>${p.replace(/&/g, "&amp;").replace(/</g, "&lt;")}</li>`).join("");
    $("editor-save").disabled = !result.ok;
  } catch (error) { $("editor-problems").innerHTML = `<li>${window.batlabEscape(error.message)}</li>`; }
}

async function saveKitchen() {
  const name = $("editor-name").value;
  try {
    const kitchen = await api("/layouts", { method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ name, rows: gridRows() }) });
    await showKitchen(kitchen.name);
    say("editor-message", `saved ${kitchen.name}: pick an agent, upload one, or train one for it above`);
  } catch (error) { say("editor-message", `refused: ${error.message}`, true); }
}
