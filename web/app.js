// The kpde playground: edit a problem file, run it through the server's API and draw the
// frames as they arrive (server-sent events). No network beyond this server.
"use strict";

const $ = (id) => document.getElementById(id);
const editor = $("editor");
const gutter = $("gutter");

const view = {
  name: "playground.kpde", // the name the text is loaded as (error messages name it)
  frames: [],
  follow: true, // the slider follows the newest frame
  history: [], // [t, linf_error]
  warnings: [],
  summary: null,
  runId: null,
  source: null,
  terminal: false,
  range: null, // [min, max] of [ρ] over the frames so far (the colour scale)
  errMax: 0,
  touchedParams: {}, // name -> value the user set (others keep the file's value)
  curvePlot: null,
  historyPlot: null,
};

// ---- base64url (the share link's fragment), padded or not ----
function encodeBase64url(text) {
  const bytes = new TextEncoder().encode(text);
  let bin = "";
  for (const b of bytes) bin += String.fromCharCode(b);
  return btoa(bin).replace(/\+/g, "-").replace(/\//g, "_").replace(/=+$/, "");
}
function decodeBase64url(s) {
  let b = s.replace(/-/g, "+").replace(/_/g, "/").replace(/=+$/, "");
  while (b.length % 4) b += "=";
  const bin = atob(b);
  return new TextDecoder().decode(Uint8Array.from(bin, (c) => c.charCodeAt(0)));
}

// ---- frames: the arrays come as base64 of little-endian f32, x of f64 (?encoding=base64) ----
const ARRAYS = ["rho", "rec", "exact", "error"];
function decodeF32(b64) {
  const bin = atob(b64);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return new Float32Array(bytes.buffer);
}
// Typed arrays for 2-D (four bytes a value for the frames kept); plain arrays with null for
// the non-finite values of 1-D curves, which uPlot draws as gaps.
function decodeFrame(f) {
  if (f.encoding === "base64-f32le") {
    if (typeof f.x === "string") {
      const bin = atob(f.x);
      const bytes = new Uint8Array(bin.length);
      for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
      f.x = Array.from(new Float64Array(bytes.buffer));
    }
    for (const k of ARRAYS) {
      if (typeof f[k] !== "string") continue;
      const a = decodeF32(f[k]);
      f[k] = f.shape.length === 1 ? Array.from(a, (v) => (isFinite(v) ? v : null)) : a;
    }
  }
  return f;
}
const finite = (v) => v !== null && v !== undefined && isFinite(v);
// Nine significant digits: an f32 read back exactly.
const digits = (v) => (finite(v) ? String(Number(v.toPrecision(9))) : "");

// ---- status ----
function setStatus(s, text) {
  const el = $("status");
  el.textContent = s;
  el.dataset.status = s;
  $("progress-text").textContent = text || "";
  const running = s === "running";
  $("run").disabled = running;
  $("pause").disabled = !running;
  $("resume").disabled = !running;
  $("stop").disabled = !running;
}

// ---- the editor: line numbers, the loader's message at its line ----
function updateGutter(errLine) {
  const n = editor.value.split("\n").length;
  const out = [];
  for (let i = 1; i <= n; i++) out.push(i === errLine ? `<span class="err">${i}</span>` : String(i));
  gutter.innerHTML = out.join("\n") + "\n";
  gutter.scrollTop = editor.scrollTop;
}

// The line a loader message is about: "line N" of a TOML syntax error, else the line of its
// key (`pde.f` is `f = …` under `[pde]`), else the key's section header.
function errorLine(text, key, message) {
  const m = /line (\d+)/.exec(message || "");
  if (m) return Number(m[1]);
  if (!key || key.startsWith("--")) return null;
  const dot = key.indexOf(".");
  const sect = dot > 0 ? key.slice(0, dot) : null;
  const name = (dot > 0 ? key.slice(dot + 1) : key).replace(/^"|"$/g, "");
  const lines = text.split("\n");
  let cur = null;
  let header = null;
  for (let i = 0; i < lines.length; i++) {
    const l = lines[i].trim();
    const s = /^\[\s*([^\]]+?)\s*\]/.exec(l);
    if (s) {
      cur = s[1];
      if (cur === sect && header === null) header = i + 1;
      continue;
    }
    if (cur !== sect) continue;
    const k = /^("?)([^"=]+?)\1\s*=/.exec(l);
    if (k && k[2].trim() === name) return i + 1;
  }
  return header;
}

function showError(error, key) {
  const box = $("error-message");
  if (!error) {
    box.hidden = true;
    box.textContent = "";
    updateGutter(null);
    return;
  }
  const line = errorLine(editor.value, key, error);
  box.hidden = false;
  box.textContent = (line ? `line ${line}: ` : "") + error;
  updateGutter(line);
}

// ---- settings ----
function collectSettings() {
  const s = {};
  for (const el of document.querySelectorAll("#controls [data-key]")) {
    const v = el.value.trim();
    if (v === "") continue;
    const k = el.dataset.key;
    s[k] = ["threads", "frames", "slice_axis"].includes(k) ? Number(v) : v;
  }
  if (Object.keys(view.touchedParams).length) s.params = { ...view.touchedParams };
  return s;
}

function applySettings(q) {
  for (const el of document.querySelectorAll("#controls [data-key]")) {
    const v = q.get(el.dataset.key);
    if (v !== null) el.value = v;
  }
  for (const [k, v] of q.entries()) {
    if (k.startsWith("params.")) view.touchedParams[k.slice(7)] = Number(v);
  }
}

function buildParams(params) {
  const box = $("params");
  box.innerHTML = "";
  for (const [name, fileValue] of Object.entries(params || {})) {
    const value = name in view.touchedParams ? view.touchedParams[name] : fileValue;
    const span = Math.abs(fileValue) > 0 ? 2 * Math.abs(fileValue) : 1;
    const lo = fileValue >= 0 ? 0 : -span;
    const hi = fileValue >= 0 ? span : 0;
    const label = document.createElement("label");
    label.innerHTML = `<span>${name}</span><input type="range" min="${lo}" max="${hi}" step="${(hi - lo) / 200}"><output></output>`;
    const input = label.querySelector("input");
    const out = label.querySelector("output");
    input.id = `param-${name}`;
    input.value = value;
    out.textContent = Number(value).toPrecision(4);
    input.addEventListener("input", () => {
      view.touchedParams[name] = Number(input.value);
      out.textContent = Number(input.value).toPrecision(4);
      scheduleCheck();
    });
    box.appendChild(label);
  }
}

// ---- check (as the user types) ----
let checkTimer = null;
let checkSeq = 0;
function scheduleCheck() {
  clearTimeout(checkTimer);
  checkTimer = setTimeout(doCheck, 350);
}
async function doCheck() {
  const seq = ++checkSeq;
  const body = { problem: editor.value, name: view.name, settings: collectSettings() };
  let r, j;
  try {
    r = await fetch("/api/check", { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify(body) });
    j = await r.json();
  } catch (e) {
    return;
  }
  if (seq !== checkSeq) return;
  if (!r.ok) {
    showError(j.error, j.key);
    return;
  }
  showError(null);
  $("title").textContent = `${j.title} — ${j.dim}-D, h = ${j.h}, ε = ${j.eps}`;
  $("check-text").textContent = j.text;
  buildParams(j.params);
}

// ---- gallery ----
async function loadGallery() {
  const list = await (await fetch("/api/problems")).json();
  const ul = $("gallery");
  ul.innerHTML = "";
  for (const p of list) {
    const li = document.createElement("li");
    li.dataset.name = p.name;
    li.innerHTML = `<span></span><span class="dim"></span>`;
    li.firstChild.textContent = p.title;
    li.lastChild.textContent = `${p.name}${p.dim ? `, ${p.dim}-D` : ""}`;
    li.addEventListener("click", () => openFile(p.name));
    ul.appendChild(li);
  }
  return list;
}

async function openFile(name) {
  const r = await fetch(`/api/problems/${encodeURIComponent(name)}`);
  if (!r.ok) {
    showError((await r.json()).error);
    return false;
  }
  editor.value = await r.text();
  view.name = name;
  view.touchedParams = {};
  for (const li of document.querySelectorAll("#gallery li")) li.classList.toggle("current", li.dataset.name === name);
  updateGutter(null);
  await doCheck();
  return true;
}

// ---- plots ----
function clearPlots() {
  if (view.curvePlot) view.curvePlot.destroy();
  if (view.historyPlot) view.historyPlot.destroy();
  view.curvePlot = null;
  view.historyPlot = null;
  $("curve").innerHTML = "";
  $("history").innerHTML = "";
  for (const id of ["heatmap", "errmap"]) {
    const c = $(id);
    c.getContext("2d").clearRect(0, 0, c.width, c.height);
  }
}

function plotWidth(el) {
  return Math.max(400, Math.min(900, el.clientWidth || 800));
}

// Vertical lines at the warnings' positions (x for the curve, t for the history).
function warningLines(coord) {
  return (u) => {
    const ctx = u.ctx;
    ctx.save();
    ctx.strokeStyle = "#c77c00";
    ctx.setLineDash([5, 4]);
    ctx.lineWidth = 1.5;
    for (const w of view.warnings) {
      const v = coord(w);
      if (v === null || v === undefined || !isFinite(v)) continue;
      const px = u.valToPos(v, "x", true);
      if (px < u.bbox.left || px > u.bbox.left + u.bbox.width) continue;
      ctx.beginPath();
      ctx.moveTo(px, u.bbox.top);
      ctx.lineTo(px, u.bbox.top + u.bbox.height);
      ctx.stroke();
    }
    ctx.restore();
  };
}

function drawCurve(f) {
  const data = [f.x, f.rho, f.rec];
  const series = [
    { label: "x" },
    { label: "ρ_i (coefficients)", stroke: "#9aa3ad", width: 1, dash: [3, 3] },
    { label: "[ρ]", stroke: "#2457c5", width: 1.5 },
  ];
  if (f.exact) {
    data.push(f.exact);
    series.push({ label: "exact", stroke: "#d13b2f", width: 3, alpha: 0.5 });
  }
  if (view.curvePlot && view.curvePlot.series.length === series.length) {
    view.curvePlot.setData(data);
    return;
  }
  if (view.curvePlot) view.curvePlot.destroy();
  const el = $("curve");
  el.innerHTML = "";
  view.curvePlot = new uPlot(
    {
      width: plotWidth(el),
      height: 360,
      scales: { x: { time: false } },
      axes: [{ label: "x" }, {}],
      series,
      hooks: { draw: [warningLines((w) => (w.x && w.x.length ? w.x[0] : null))] },
    },
    data,
    el,
  );
}

// Viridis, at nine stops (interpolated between).
const VIRIDIS = [
  [68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141],
  [39, 173, 129], [92, 200, 99], [170, 220, 50], [253, 231, 37],
];
function colour(u) {
  if (!isFinite(u)) return [255, 0, 255];
  const v = Math.min(1, Math.max(0, u)) * (VIRIDIS.length - 1);
  const i = Math.min(VIRIDIS.length - 2, Math.floor(v));
  const a = v - i;
  return VIRIDIS[i].map((c, k) => Math.round(c + a * (VIRIDIS[i + 1][k] - c)));
}

function niceTicks(lo, hi, n) {
  const out = [];
  for (let k = 0; k <= n; k++) out.push(lo + ((hi - lo) * k) / n);
  return out;
}

// A heat map of `values` (rows: the first shown axis, to the right; columns: the second, up)
// with axes in x units and a colour bar.
function drawMap(canvas, f, values, lo, hi, axisNames) {
  const ctx = canvas.getContext("2d");
  const W = canvas.width;
  const H = canvas.height;
  const m = { left: 52, right: 78, top: 10, bottom: 40 };
  // The plot area keeps the box's aspect ratio (a square box is drawn square).
  const boxW = W - m.left - m.right;
  const boxH = H - m.top - m.bottom;
  const aspect = (f.upper[0] - f.lower[0] || 1) / (f.upper[1] - f.lower[1] || 1);
  const pw = Math.round(Math.min(boxW, boxH * aspect));
  const ph = Math.round(Math.min(boxH, boxW / aspect));
  ctx.clearRect(0, 0, W, H);
  const [n0, n1] = f.shape;
  const img = new ImageData(n0, n1);
  const span = hi > lo ? hi - lo : 1;
  for (let i = 0; i < n0; i++) {
    for (let j = 0; j < n1; j++) {
      const v = values[i * n1 + j];
      const c = colour(finite(v) ? (v - lo) / span : NaN);
      const p = ((n1 - 1 - j) * n0 + i) * 4;
      img.data[p] = c[0];
      img.data[p + 1] = c[1];
      img.data[p + 2] = c[2];
      img.data[p + 3] = 255;
    }
  }
  const off = document.createElement("canvas");
  off.width = n0;
  off.height = n1;
  off.getContext("2d").putImageData(img, 0, 0);
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(off, m.left, m.top, pw, ph);
  ctx.strokeStyle = "#444";
  ctx.strokeRect(m.left, m.top, pw, ph);
  ctx.fillStyle = "#222";
  ctx.font = "11px sans-serif";
  ctx.textAlign = "center";
  for (const x of niceTicks(f.lower[0], f.upper[0], 4)) {
    const px = m.left + ((x - f.lower[0]) / (f.upper[0] - f.lower[0] || 1)) * pw;
    ctx.fillText(x.toPrecision(3), px, m.top + ph + 14);
  }
  ctx.fillText(axisNames[0], m.left + pw / 2, m.top + ph + 30);
  ctx.textAlign = "right";
  for (const y of niceTicks(f.lower[1], f.upper[1], 4)) {
    const py = m.top + ph - ((y - f.lower[1]) / (f.upper[1] - f.lower[1] || 1)) * ph;
    ctx.fillText(y.toPrecision(3), m.left - 4, py + 4);
  }
  ctx.save();
  ctx.translate(12, m.top + ph / 2);
  ctx.rotate(-Math.PI / 2);
  ctx.textAlign = "center";
  ctx.fillText(axisNames[1], 0, 0);
  ctx.restore();
  // The colour bar.
  const bx = m.left + pw + 14;
  for (let k = 0; k < ph; k++) {
    const c = colour(1 - k / (ph - 1));
    ctx.fillStyle = `rgb(${c[0]},${c[1]},${c[2]})`;
    ctx.fillRect(bx, m.top + k, 14, 1);
  }
  ctx.strokeRect(bx, m.top, 14, ph);
  ctx.fillStyle = "#222";
  ctx.textAlign = "left";
  for (const v of niceTicks(lo, hi, 4)) {
    const py = m.top + ph - ((v - lo) / span) * ph;
    ctx.fillText(v.toPrecision(3), bx + 18, py + 4);
  }
  // Warnings at their points (projected on the shown axes).
  for (const w of view.warnings) {
    if (!w.x || w.x.length < 2) continue;
    const x = w.x[f.axes[0]];
    const y = w.x[f.axes[1]];
    const px = m.left + ((x - f.lower[0]) / (f.upper[0] - f.lower[0] || 1)) * pw;
    const py = m.top + ph - ((y - f.lower[1]) / (f.upper[1] - f.lower[1] || 1)) * ph;
    ctx.beginPath();
    ctx.arc(px, py, 6, 0, 2 * Math.PI);
    ctx.lineWidth = 2;
    ctx.strokeStyle = "#fff";
    ctx.stroke();
    ctx.lineWidth = 1;
    ctx.strokeStyle = "#c77c00";
    ctx.stroke();
  }
}

const AXIS = ["x", "y", "z"];
function drawFrame(f) {
  if (f.shape.length === 1) {
    $("maps").hidden = true;
    $("curve").hidden = false;
    drawCurve(f);
  } else {
    $("maps").hidden = false;
    $("curve").hidden = true;
    const [lo, hi] = view.range;
    const names = f.axes.map((a) => AXIS[a]);
    drawMap($("heatmap"), f, f.rec, lo, hi, names);
    $("errmap-fig").hidden = !f.error;
    if (f.error) {
      const err = Float32Array.from(f.error, (v) => Math.abs(v));
      drawMap($("errmap"), f, err, 0, view.errMax || 1e-300, names);
    }
  }
  const k = view.frames.indexOf(f);
  const slice = f.slice ? `, slice ${AXIS[f.slice.axis]} = ${f.slice.x.toPrecision(4)}` : "";
  $("time-label").textContent = `t = ${f.t.toPrecision(6)} (step ${f.step}), frame ${k + 1} of ${view.frames.length}${slice}`;
}

function drawHistory() {
  const pts = view.history.filter(([, e]) => e !== null && e > 0);
  const data = [pts.map((p) => p[0]), pts.map((p) => p[1])];
  if (view.historyPlot) {
    view.historyPlot.setData(data);
    return;
  }
  if (!pts.length) return;
  const el = $("history");
  view.historyPlot = new uPlot(
    {
      width: plotWidth(el),
      height: 200,
      scales: { x: { time: false }, y: { distr: 3 } },
      axes: [{ label: "t" }, { label: "linf error", size: 70, values: (u, vals) => vals.map((v) => (v === null ? "" : v.toExponential(0))) }],
      series: [{ label: "t" }, { label: "max |ρ − [ρ]|", stroke: "#2457c5", width: 1.5 }],
      hooks: { draw: [warningLines((w) => w.t)] },
    },
    data,
    el,
  );
}

// ---- a run ----
function resetView() {
  if (view.source) view.source.close();
  view.source = null;
  view.frames = [];
  view.history = [];
  view.warnings = [];
  view.summary = null;
  view.runId = null;
  view.terminal = false;
  view.range = null;
  view.errMax = 0;
  view.follow = true;
  clearPlots();
  $("warnings").innerHTML = "";
  $("banner").hidden = true;
  const slider = $("time-slider");
  slider.max = 0;
  slider.value = 0;
  slider.disabled = true;
  $("time-label").textContent = "no frames yet";
  for (const id of ["linf-error", "sum-steps", "sum-dt", "sum-estimate", "sum-wall"]) $(id).textContent = "–";
  for (const id of ["download-summary", "download-csv", "download-png"]) $(id).disabled = true;
}

function onFrame(f) {
  view.frames.push(f);
  let lo = Infinity;
  let hi = -Infinity;
  for (const v of f.rec) {
    if (!finite(v)) continue;
    if (v < lo) lo = v;
    if (v > hi) hi = v;
  }
  if (f.error) {
    for (const v of f.error) if (finite(v)) view.errMax = Math.max(view.errMax, Math.abs(v));
  }
  view.range = view.range ? [Math.min(view.range[0], lo), Math.max(view.range[1], hi)] : [lo, hi];
  if (f.linf_error !== null && f.linf_error !== undefined) view.history.push([f.t, f.linf_error]);
  const slider = $("time-slider");
  slider.disabled = false;
  slider.max = view.frames.length - 1;
  if (view.follow) {
    slider.value = view.frames.length - 1;
    drawFrame(f);
  }
  drawHistory();
  $("download-csv").disabled = false;
  $("download-png").disabled = false;
}

function onWarning(w) {
  view.warnings.push(w);
  const li = document.createElement("li");
  li.dataset.kind = w.kind;
  li.innerHTML = `<span class="kind"></span><span class="where"></span> <span class="msg"></span>`;
  li.querySelector(".kind").textContent = w.kind;
  li.querySelector(".where").textContent = `t = ${Number(w.t).toPrecision(4)}, x = (${w.x.map((v) => Number(v).toPrecision(4)).join(", ")}):`;
  li.querySelector(".msg").textContent = w.message;
  $("warnings").appendChild(li);
  $("banner").hidden = false;
  const cur = view.frames[Number($("time-slider").value)];
  if (cur) drawFrame(cur);
  if (view.historyPlot) view.historyPlot.redraw();
}

function onProgress(p) {
  if (p.linf_error !== null && p.linf_error !== undefined) view.history.push([p.t, p.linf_error]);
  $("progress-text").textContent = `t = ${Number(p.t).toPrecision(5)}, step ${p.step}`;
  drawHistory();
}

function showSummary(s, linfText) {
  view.summary = s;
  $("linf-error").textContent = linfText || (s.linf_error !== undefined ? String(s.linf_error) : "–");
  $("sum-steps").textContent = s.steps ?? "–";
  $("sum-dt").textContent = s.dt !== undefined ? Number(s.dt).toPrecision(6) : "–";
  const e = s.error_estimate;
  $("sum-estimate").textContent = e ? `${Number(e.value).toExponential(2)}${e.vouched ? "" : " (not vouched for)"}` : "–";
  $("sum-wall").textContent = s.wall_seconds !== undefined ? `${Number(s.wall_seconds).toFixed(3)} s` : "–";
  $("download-summary").disabled = false;
}

async function startRun() {
  resetView();
  setStatus("running", "starting …");
  const body = { problem: editor.value, name: view.name, settings: collectSettings() };
  let r, j;
  try {
    r = await fetch("/api/runs", { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify(body) });
    j = await r.json();
  } catch (e) {
    setStatus("failed", `the server did not answer: ${e}`);
    return;
  }
  if (!r.ok) {
    showError(j.error, j.key);
    setStatus("failed", r.status === 429 ? "the server is busy" : "bad input");
    return;
  }
  showError(null);
  view.runId = j.id;
  // The 2-D and 3-D views draw [ρ] and the error map: only those are asked for (half the
  // bytes of a frame); 1-D draws ρ, [ρ] and the exact solution, and keeps the error for the CSV.
  const arrays = j.dim > 1 ? "&arrays=rec,error" : "";
  const es = new EventSource(`/api/runs/${j.id}/events?encoding=base64${arrays}`);
  view.source = es;
  es.addEventListener("frame", (e) => onFrame(decodeFrame(JSON.parse(e.data))));
  es.addEventListener("warning", (e) => onWarning(JSON.parse(e.data)));
  es.addEventListener("progress", (e) => onProgress(JSON.parse(e.data)));
  const end = (status, text) => {
    view.terminal = true;
    es.close();
    setStatus(status, text);
  };
  es.addEventListener("done", (e) => {
    const d = JSON.parse(e.data);
    showSummary(d.summary, d.linf_error_text);
    end("done", `${d.summary.steps} steps in ${Number(d.summary.wall_seconds).toFixed(3)} s`);
  });
  es.addEventListener("failed", (e) => {
    const d = JSON.parse(e.data);
    view.summary = d.summary;
    $("download-summary").disabled = false;
    showError(d.error, null);
    end("failed", "the solve failed");
  });
  es.addEventListener("cancelled", (e) => {
    const d = JSON.parse(e.data);
    end("cancelled", `stopped at t = ${Number(d.t).toPrecision(5)}, step ${d.step}`);
  });
  es.onerror = () => {
    if (view.terminal || view.source !== es) return;
    end("failed", "lost the connection to the server");
  };
}

async function control(path, method) {
  if (view.runId === null) return;
  await fetch(`/api/runs/${view.runId}${path}`, { method });
}

// ---- downloads and the share link ----
function download(name, blob) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = name;
  document.body.appendChild(a);
  a.click();
  setTimeout(() => {
    URL.revokeObjectURL(a.href);
    a.remove();
  }, 0);
}

function frameCsv(f) {
  const rows = [];
  // The arrays the frame holds (a 2-D run's frames bring [ρ] and the error only).
  const names = ARRAYS.filter((k) => f[k]);
  const values = (k) => names.map((n) => digits(f[n][k]));
  if (f.shape.length === 1) {
    rows.push(["x"].concat(names).join(","));
    for (let i = 0; i < f.x.length; i++) rows.push([f.x[i]].concat(values(i)).join(","));
  } else {
    const [n0, n1] = f.shape;
    const a = f.axes.map((k) => AXIS[k]);
    rows.push([a[0], a[1]].concat(names).join(","));
    for (let i = 0; i < n0; i++) {
      for (let j = 0; j < n1; j++) {
        const x = f.lower[0] + (n0 > 1 ? ((f.upper[0] - f.lower[0]) * i) / (n0 - 1) : 0);
        const y = f.lower[1] + (n1 > 1 ? ((f.upper[1] - f.lower[1]) * j) / (n1 - 1) : 0);
        rows.push([x, y].concat(values(i * n1 + j)).join(","));
      }
    }
  }
  return rows.join("\n") + "\n";
}

function shareLink() {
  const url = new URL(location.origin + location.pathname);
  const s = collectSettings();
  for (const [k, v] of Object.entries(s)) {
    if (k === "params") for (const [p, pv] of Object.entries(v)) url.searchParams.set(`params.${p}`, pv);
    else url.searchParams.set(k, v);
  }
  return `${url.toString()}#problem=${encodeBase64url(editor.value)}`;
}

// ---- wiring ----
function wire() {
  editor.addEventListener("input", () => {
    updateGutter(null);
    scheduleCheck();
  });
  editor.addEventListener("scroll", () => {
    gutter.scrollTop = editor.scrollTop;
  });
  for (const el of document.querySelectorAll("#controls [data-key]")) el.addEventListener("change", scheduleCheck);
  $("run").addEventListener("click", startRun);
  $("pause").addEventListener("click", async () => {
    await control("/pause", "POST");
    $("progress-text").textContent += " (paused)";
  });
  $("resume").addEventListener("click", () => control("/resume", "POST"));
  $("stop").addEventListener("click", () => control("", "DELETE"));
  $("reset").addEventListener("click", async () => {
    if (view.runId !== null && !view.terminal) await control("", "DELETE");
    resetView();
    setStatus("idle");
  });
  $("time-slider").addEventListener("input", (e) => {
    const k = Number(e.target.value);
    view.follow = k === view.frames.length - 1;
    if (view.frames[k]) drawFrame(view.frames[k]);
  });
  $("download-summary").addEventListener("click", () => {
    if (view.summary) download("summary.json", new Blob([JSON.stringify(view.summary, null, 2) + "\n"], { type: "application/json" }));
  });
  $("download-csv").addEventListener("click", () => {
    const f = view.frames[Number($("time-slider").value)];
    if (f) download(`frame-${String(f.step).padStart(6, "0")}.csv`, new Blob([frameCsv(f)], { type: "text/csv" }));
  });
  $("download-png").addEventListener("click", () => {
    const f = view.frames[Number($("time-slider").value)];
    if (!f) return;
    const canvas = f.shape.length === 1 ? view.curvePlot && view.curvePlot.ctx.canvas : $("heatmap");
    if (canvas) canvas.toBlob((b) => download(`frame-${String(f.step).padStart(6, "0")}.png`, b), "image/png");
  });
  $("share").addEventListener("click", async () => {
    const link = shareLink();
    $("share-link").value = link;
    try {
      await navigator.clipboard.writeText(link);
    } catch (e) {
      // No clipboard (an insecure origin, or no permission): the link is in the field.
    }
  });
}

async function init() {
  wire();
  setStatus("idle");
  const q = new URLSearchParams(location.search);
  const frag = new URLSearchParams(location.hash.slice(1));
  let list = [];
  try {
    list = await loadGallery();
  } catch (e) {
    showError(`could not list the served problems: ${e}`);
  }
  applySettings(q);
  if (frag.has("problem")) {
    try {
      editor.value = decodeBase64url(frag.get("problem"));
    } catch (e) {
      showError(`the link's #problem= is not base64url: ${e}`);
      return;
    }
    view.name = "playground.kpde";
    updateGutter(null);
    await doCheck();
  } else if (q.get("file")) {
    const touched = { ...view.touchedParams };
    if (!(await openFile(q.get("file")))) return;
    view.touchedParams = touched;
    await doCheck();
  } else if (list.length) {
    await openFile(list[0].name);
  } else {
    updateGutter(null);
  }
  if (q.get("run") === "1") await startRun();
}

init();
