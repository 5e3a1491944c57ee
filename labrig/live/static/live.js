// The labrig live page: renders /api/state, updated from the /api/events stream (server-sent events).
"use strict";

const $ = (id) => document.getElementById(id);
const RUN_COLOURS = ["#1f77b4", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"];
let lastState = null;
let shownFrame = null;

function khz(hz) { return hz == null ? "–" : (hz / 1e3).toFixed(hz % 1000 === 0 ? 0 : 2) + " kHz"; }
function duration(s) {
  if (s == null) return "–";
  const m = Math.floor(s / 60), r = Math.round(s % 60);
  return m ? `${m} min ${r} s` : `${r} s`;
}

function token() { return $("token").value.trim(); }
(function tokenFromHash() {
  const match = /token=([^&]+)/.exec(location.hash);
  if (match) { sessionStorage.setItem("labrig-token", decodeURIComponent(match[1])); history.replaceState(null, "", location.pathname); }
  $("token").value = sessionStorage.getItem("labrig-token") || "";
  $("token").addEventListener("change", () => sessionStorage.setItem("labrig-token", token()));
})();

async function post(path, body) {
  const response = await fetch(path, {
    method: "POST", headers: {"Content-Type": "application/json", "X-Labrig-Token": token()},
    body: JSON.stringify(body || {}),
  });
  const reply = await response.json().catch(() => ({}));
  if (!response.ok) throw new Error(reply.error || `HTTP ${response.status}`);
  return reply;
}

$("stop").addEventListener("click", async () => {
  $("control-message").textContent = "";
  try { await post("/api/stop"); $("control-message").textContent = "stopping: output going OFF…"; }
  catch (err) { $("control-message").textContent = err.message; }
});

async function answerPrompt(answer) {
  $("prompt-error").textContent = "";
  const id = $("prompt").dataset.id;
  try { await post("/api/prompt", {id, answer}); $("prompt").hidden = true; }
  catch (err) { $("prompt-error").textContent = err.message; }
}
$("prompt-answer").addEventListener("click", () => answerPrompt(""));

function renderPrompt(prompt, canAnswer) {
  $("prompt").hidden = !prompt;
  if (!prompt) return;
  const choices = Object.entries(prompt.choices || {});
  if ($("prompt").dataset.id !== prompt.id) {  // a new prompt: its facts and buttons (e.g. the gain's yes / no)
    $("prompt").dataset.id = prompt.id;
    $("prompt-error").textContent = "";
    $("prompt-message").textContent = prompt.message;
    const details = Object.entries(prompt.details || {});
    $("prompt-details").replaceChildren(...details.flatMap(([label, value]) => [
      Object.assign(document.createElement("dt"), {textContent: label}),
      Object.assign(document.createElement("dd"), {textContent: value})]));
    $("prompt-details").hidden = details.length === 0;
    $("prompt-choices").replaceChildren(...choices.map(([answer, label]) => {
      const button = Object.assign(document.createElement("button"), {type: "button", textContent: label});
      button.dataset.answer = answer;
      button.addEventListener("click", () => answerPrompt(answer));
      return button;
    }));
  }
  $("prompt-answer").hidden = !canAnswer || choices.length > 0;
  $("prompt-choices").hidden = !canAnswer || choices.length === 0;  // read-only: shown, not answerable
}

function renderText(s) {
  $("session").textContent = s.session;
  $("status").textContent = s.status + (s.status_detail ? ` (${s.status_detail})` : "");
  $("status").className = "badge " + s.status;
  $("mode").textContent = s.mode;
  $("progress").max = s.total || 1;
  $("progress").value = s.done || 0;
  $("steps").textContent = `${s.done} of ${s.total}`;
  $("run").textContent = s.run == null ? "–" : `${s.run} of ${s.plan.repeats}`;
  $("eta").textContent = duration(s.eta_s);
  $("freq").textContent = khz(s.freq_hz);
  $("volts").textContent = s.pzt_volts == null ? "–" : `${s.pzt_volts} V peak`;
  const out = s.output_on;
  $("output").textContent = out == null ? "unknown" : out ? "ON" : "off";
  $("output").className = out ? "on" : "off";
  $("control").hidden = s.mode !== "live" || s.status !== "running";
  renderPrompt(s.prompt, s.mode === "live");  // the read-only view shows the prompt but cannot answer it
}

function renderLatest(latest) {
  if (!latest) return;
  const speed = latest.speed_mm_s == null ? (latest.analysed ? "no speed" : "analysing…")
    : `${latest.speed_mm_s.toFixed(2)} ± ${(latest.speed_se_mm_s ?? 0).toFixed(2)} mm/s`;
  $("latest-title").textContent = `${latest.step_id}: run ${latest.run}, ${khz(latest.freq_hz)}, ${speed}` +
    (latest.frames_found == null ? "" : `, dot found in ${latest.frames_found} of ${latest.frames} frames`);
  if (latest.frame_step_id && latest.frame_step_id !== shownFrame) {  // the newest step with its tracked path
    shownFrame = latest.frame_step_id;
    $("frame").src = `/api/frame/${encodeURIComponent(shownFrame)}.jpg`;
    $("frame").hidden = false;
    $("frame-caption").textContent = `first frame of ${shownFrame}, tracked path in green, last position in red`;
  }
  $("flags").replaceChildren(...latest.flags.map((flag) => Object.assign(document.createElement("li"), {textContent: flag})));
}

function renderLog(log) {
  $("log").replaceChildren(...(log || []).slice().reverse().map((entry) => Object.assign(
    document.createElement("li"), {className: entry.level, textContent: `${entry.t} ${entry.level}: ${entry.message}`})));
}

function plotTraces(s) {
  const traces = [{x: s.model.freq_hz.map((f) => f / 1e3), y: s.model.speed_mm_s, mode: "lines", name: "model",
                   line: {color: "#444", width: 1.5}, meta: "model", hoverinfo: "skip"}];
  const runs = [...new Set(s.points.map((p) => p.run))].sort((a, b) => a - b);
  for (const run of runs) {
    const pts = s.points.filter((p) => p.run === run && p.speed_mm_s != null);
    traces.push({x: pts.map((p) => p.freq_hz / 1e3), y: pts.map((p) => p.speed_mm_s), mode: "markers",
                 name: `run ${run}`, meta: "measured", marker: {color: RUN_COLOURS[(run - 1) % RUN_COLOURS.length], size: 7},
                 text: pts.map((p) => p.rule ? `placed by: ${p.rule}` : ""),
                 hovertemplate: "%{x:.3f} kHz, %{y:.2f} mm/s<br>%{text}<extra>run " + run + "</extra>",
                 error_y: {type: "data", array: pts.map((p) => p.speed_se_mm_s ?? 0), visible: true}});
  }
  const planned = s.planned || [];
  if (planned.length) {  // an adaptive sweep's decided frequencies not measured yet: the refinement to come
    traces.push({x: planned.map((p) => p.freq_hz / 1e3), y: planned.map(() => 0), mode: "markers", meta: "planned",
                 name: "planned next", marker: {symbol: "line-ns-open", size: 14, color: "#9467bd"},
                 text: planned.map((p) => `placed by: ${p.rule}`),
                 hovertemplate: "%{x:.3f} kHz planned<br>%{text}<extra></extra>"});
  }
  return traces;
}

function plotLayout(s) {
  const shapes = s.regions.map((r) => ({type: "rect", xref: "x", yref: "paper", x0: r.from_hz / 1e3, x1: r.to_hz / 1e3,
    y0: 0, y1: 1, line: {width: 0}, layer: "below", fillcolor: r.direction === "forward" ? "#2ca02c" : "#d62728", opacity: 0.08}));
  const annotations = [];
  for (const [name, hz] of Object.entries(s.resonances_hz || {})) {
    shapes.push({type: "line", xref: "x", yref: "paper", x0: hz / 1e3, x1: hz / 1e3, y0: 0, y1: 1,
                 line: {dash: "dot", width: 1, color: "#888"}});
    annotations.push({x: hz / 1e3, y: 1, xref: "x", yref: "paper", text: name, showarrow: false, yanchor: "bottom", font: {size: 10}});
  }
  for (const [key, colour] of [["forward_peak", "#2ca02c"], ["backward_peak", "#d62728"]]) {
    const peak = (s.peaks || {})[key];
    if (!peak) continue;  // the measured peak ± 2 standard errors (labrig.analysis.peaks)
    const lo = (peak.freq_hz - 2 * peak.freq_se_hz) / 1e3, hi = (peak.freq_hz + 2 * peak.freq_se_hz) / 1e3;
    shapes.push({type: "rect", xref: "x", yref: "paper", x0: lo, x1: hi, y0: 0, y1: 1, line: {width: 0},
                 layer: "below", fillcolor: colour, opacity: 0.25});
    annotations.push({x: peak.freq_hz / 1e3, y: 0, xref: "x", yref: "paper", yanchor: "top", showarrow: false,
                      font: {size: 10, color: colour},
                      text: `${(peak.freq_hz / 1e3).toFixed(2)} ± ${(peak.freq_se_hz / 1e3).toFixed(2)} kHz`});
  }
  return {margin: {l: 50, r: 10, t: 20, b: 40}, xaxis: {title: {text: "frequency (kHz)"}},
          yaxis: {title: {text: "speed (mm/s)"}, zeroline: true}, legend: {orientation: "h", y: -0.25},
          shapes, annotations, uirevision: "keep"};
}

function render(s) {
  lastState = s;
  renderText(s);
  renderLatest(s.latest);
  renderLog(s.log);
  Plotly.react($("plot"), plotTraces(s), plotLayout(s), {responsive: true, displaylogo: false});
  $("plot").dataset.points = String(s.points.filter((p) => p.speed_mm_s != null).length);
}

function connect() {
  const source = new EventSource("/api/events");
  source.addEventListener("state", (event) => render(JSON.parse(event.data)));
  source.onerror = () => {
    if (lastState && lastState.status !== "running") source.close();  // the run has ended; keep the last page
  };
}

fetch("/api/state").then((r) => r.json()).then(render).catch(() => {});
connect();
