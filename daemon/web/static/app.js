// The operator's page: one live stream (server-sent events) for the trace, results and status;
// controls are POSTs with a JSON body and, where the daemon asks for one, the bearer token.
// The token comes from this page's own URL (?token=...) and is kept in memory only: no cookie.
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token");
const $ = (id) => document.getElementById(id);
const live = new TraceChart($("trace"));
const past = new TraceChart($("history-trace"));
const stats = { updates: 0, draws: 0, latencies_ms: [], last_latency_ms: null };
window.stemflexStats = stats;
let openPlot = null, pendingLatency = null, lastStatus = null, historyRows = [], sortKey = "start_time", sortDir = -1;

function withToken(url) { return TOKEN ? url + (url.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(TOKEN) : url; }
$("csv-link").href = withToken("/api/plots.csv");

// -- live stream --------------------------------------------------------------------------
function connect() {
  const es = new EventSource(withToken("/api/live"));
  es.onopen = () => { $("conn").textContent = "live"; $("conn").className = "conn ok"; };
  es.onerror = () => { $("conn").textContent = "no connection to the daemon"; $("conn").className = "conn bad"; };
  es.addEventListener("snapshot", (e) => {
    const s = JSON.parse(e.data);
    live.clear();
    if (s.trace) {
      showPlot(s.trace);
      live.setTrace(s.trace.x, s.trace.f);
      live.setPeaks(s.trace.peaks);
    }
    if (s.result) showResult(s.result, !s.trace || s.trace.ended);
    if (s.status) showStatus(s.status);
  });
  es.addEventListener("trace", (e) => {
    const t = JSON.parse(e.data);
    if (!openPlot || openPlot.plot_id !== t.plot_id) return;
    live.extend(t.from, t.x, t.f, t.tail_x, t.tail_f);
    stats.updates++;
    pendingLatency = t.sample_wall_ns;
  });
  es.addEventListener("peaks", (e) => { const p = JSON.parse(e.data); if (openPlot && p.plot_id === openPlot.plot_id) live.setPeaks(p); });
  es.addEventListener("plot", (e) => {
    const p = JSON.parse(e.data);
    if (p.event === "start") { live.clear(); showPlot(p); }
    else if (openPlot && p.plot_id === openPlot.plot_id) { openPlot.ended = true; $("trace-note").textContent = "ended (" + p.reason + ")"; }
  });
  es.addEventListener("result", (e) => { showResult(JSON.parse(e.data), true); loadHistory(); });
  es.addEventListener("status", (e) => showStatus(JSON.parse(e.data)));
}

function showPlot(p) {
  openPlot = { plot_id: p.plot_id, start_wall_ns: p.start_wall_ns, ended: !!p.ended, geometry: p.geometry || {} };
  $("plot-id").textContent = p.plot_id;
  const g = openPlot.geometry;
  live.xHint = g.spacing_mm && g.beams ? g.spacing_mm * g.beams + (g.length_mm || 0) * 0.6 : 0;
  $("trace-note").textContent = p.ended ? "ended" : "";
}

function frame() {
  if (live.draw()) {
    stats.draws++;
    if (pendingLatency) {
      const ms = Date.now() - pendingLatency / 1e6;
      stats.last_latency_ms = ms;
      stats.latencies_ms.push(ms);
      if (stats.latencies_ms.length > 2000) stats.latencies_ms.shift();
      pendingLatency = null;
    }
  }
  past.draw();
  if (openPlot && !openPlot.ended && openPlot.start_wall_ns) {
    $("elapsed").textContent = ((Date.now() - openPlot.start_wall_ns / 1e6) / 1000).toFixed(1) + " s";
  }
  requestAnimationFrame(frame);
}

// -- result card --------------------------------------------------------------------------
// every flag the pipeline and the solver set (daemon/pipeline/plot_result.py, solver/flags.py)
const FLAG_TEXT = {
  too_few_peaks: "fewer stem peaks than the model needs",
  peak_count_mismatch: "not as many peaks as stems declared",
  peak_pattern_mismatch: "the peaks are not m equal ones, then decreasing",
  peak_spread_high: "the m peaks used differ a lot from each other",
  spacing_mismatch: "the stem spacing from the peaks differs from the one declared",
  noise_high: "the force signal is noisy",
  dropout: "a device delivered nothing for a while during the plot",
  sensor_saturation: "the load cell reached its limit",
  encoder_backwards: "the bar travelled backwards",
  no_position: "no bar travel recorded",
  no_samples: "no force recorded",
  rejected_records: "some device records could not be read",
  tare_in_plot: "the load cell was tared during the plot",
  plot_interrupted: "the plot was cut short (daemon stopped)",
  plot_too_long: "the plot was open far too long",
  geometry_invalid: "the plot's geometry cannot be solved",
  solver_error: "the model could not be solved",
  processing_error: "the plot could not be processed",
  deflection_over_50deg: "stem deflection above 50° (outside the model's validated range)",
  "height_ratio_over_0.9": "bar height above 0.9 of the stem length (outside the model's validated range)",
  n_outside_fit: "outside the range of the model's fitted constants",
  no_contact: "the first stem does not reach the second (no interaction)",
  not_converged: "the model's solution did not converge",
  outside_hifi_table: "outside the exact model's table",
  trace_unexplained: "the model does not explain the trace (whole-trace fit)",
  trace_fit_failed: "the whole-trace fit failed: EI from the first peaks",
  round_bar_chain_change: "round bar: the stems in contact change with its radius (exact model least sure)",
  bar_radius_ignored: "the bar's radius is not modelled (point-bar model)",
};
function flagText(f) { return FLAG_TEXT[f] || f.replace(/_/g, " "); }
const VERDICT_TEXT = { good: "good", doubtful: "doubtful", failed: "failed" };

function showResult(card, final) {
  const r = card.result || {};
  $("result-card").dataset.verdict = card.verdict;
  $("verdict").textContent = VERDICT_TEXT[card.verdict] || card.verdict;
  $("result-plot").textContent = r.plot_id || "–";
  $("ei").textContent = r.ei_n_mm2 != null ? Math.round(r.ei_n_mm2).toLocaleString("en-US") : "no EI";
  $("r-mu").textContent = (r.m ?? "–") + " / " + (r.u ?? "–");
  $("r-fx").textContent = r.fx_peak_n != null ? r.fx_peak_n.toFixed(3) + " N" : "–";
  $("r-peaks").textContent = r.peaks_found ?? "–";
  $("r-model").textContent = r.model || "–";
  $("r-estimator").textContent = r.estimator || "–";
  const ul = $("r-flags"); ul.innerHTML = "";
  const flags = r.flags || [];
  if (!flags.length && card.verdict === "good") { const li = document.createElement("li"); li.textContent = "no doubt flagged"; li.className = "ok"; ul.appendChild(li); }
  for (const f of flags) { const li = document.createElement("li"); li.textContent = flagText(f); li.title = f; ul.appendChild(li); }
  if (r.error) { const li = document.createElement("li"); li.textContent = r.error; ul.appendChild(li); }
  if (final && openPlot && r.plot_id === openPlot.plot_id) {
    if (card.peaks) live.setPeaks(card.peaks);
    live.setModel(card.model_curve);
  }
}

// -- status -------------------------------------------------------------------------------
function bytes(n) { if (n == null) return "–"; const u = ["B", "kB", "MB", "GB", "TB"]; let i = 0; while (n >= 1000 && i < 4) { n /= 1000; i++; } return n.toFixed(i ? 1 : 0) + " " + u[i]; }

function showStatus(s) {
  lastStatus = s;
  const w = $("warnings");
  w.innerHTML = "";
  for (const text of s.warnings || []) { const d = document.createElement("div"); d.textContent = text; w.appendChild(d); }
  w.hidden = !(s.warnings || []).length;
  const op = s.open_plot;
  if (op && (!openPlot || openPlot.plot_id !== op.plot_id)) showPlot({ plot_id: op.plot_id, start_wall_ns: op.start_wall_ns, geometry: op.geometry });
  if (!op) { $("elapsed").textContent = openPlot && openPlot.ended ? "ended" : "–"; if (!openPlot) $("plot-id").textContent = "none open"; }
  const plan = s.plan;
  $("plan-current").textContent = plan ? (plan.current || "–") : "no plan";
  $("plan-next").textContent = plan ? (plan.next || "none (plan done)") : "–";
  $("plan-n").textContent = plan ? plan.index + " of " + plan.total : "–";
  $("plan-pos").textContent = plan ? plan.index + " of " + plan.total : "–";
  $("btn-start-next").disabled = $("btn-next").disabled = !plan;
  const tb = $("sources").querySelector("tbody"); tb.innerHTML = "";
  for (const src of s.sources || []) {
    const tr = document.createElement("tr");
    const gap = src.last_gap ? src.last_gap.reason + " " + (src.last_gap.seconds ?? "?") + " s, " + src.last_gap.ago_s + " s ago" : "none";
    for (const [text, cls] of [[src.name, ""], [src.connected ? "connected" : "LOST", src.connected ? "ok" : "bad"], [src.rate_hz.toFixed(0), ""], [String(src.rejected), src.rejected ? "warn" : ""], [gap, ""]]) {
      const td = document.createElement("td"); td.textContent = text; if (cls) td.className = cls; tr.appendChild(td);
    }
    tb.appendChild(tr);
  }
  const rec = s.recording || {};
  $("rec-file").textContent = rec.file ? rec.file.split("/").pop() + (rec.healthy ? "" : " (STOPPED)") : "none";
  $("rec-file").className = rec.healthy ? "" : "bad";
  $("rec-size").textContent = bytes(rec.size_bytes) + (rec.messages != null ? " · " + rec.messages.toLocaleString("en-US") + " messages" : "");
  $("disk-free").textContent = bytes(s.disk_free_bytes) + (s.disk_low ? " (LOW)" : "");
  $("disk-free").className = s.disk_low ? "bad" : "";
  const wd = s.watchdog || {};
  $("watchdog").textContent = wd.healthy ? "watchdog ok" : "watchdog: " + (wd.problem || "unhealthy");
  $("watchdog").className = "badge " + (wd.healthy ? "ok" : "bad");
}

// -- controls -----------------------------------------------------------------------------
async function control(path, body) {
  const headers = { "Content-Type": "application/json" };
  if (TOKEN) headers["Authorization"] = "Bearer " + TOKEN;
  const msg = $("message");
  msg.className = "message"; msg.textContent = "…";
  try {
    const r = await fetch("/api/" + path, { method: "POST", headers, body: JSON.stringify(body || {}), credentials: "omit", cache: "no-store" });
    const reply = await r.json();
    if (reply.ok) { msg.className = "message ok"; msg.textContent = describe(path, reply.result || {}); }
    else { msg.className = "message bad"; msg.textContent = reply.error || ("refused (" + r.status + ")"); }
    return reply;
  } catch (err) { msg.className = "message bad"; msg.textContent = "no answer from the daemon: " + err; return null; }
}
function describe(path, r) {
  const parts = [];
  if (r.ended) parts.push("ended " + r.ended);
  if (r.started) parts.push("started " + r.started);
  else if (path === "plot/next") parts.push("plan done");
  if (r.tared) parts.push("tared");
  if (r.plan && r.plan.total) parts.push("(plan: " + r.plan.index + " of " + r.plan.total + ")");
  return parts.join(", ") || "done";
}
function num(id) { const v = $(id).value.trim(); return v === "" ? null : Number(v); }
$("btn-start").onclick = () => {
  const id = $("in-plot-id").value.trim();
  if (!id) { $("message").className = "message bad"; $("message").textContent = "enter a plot id (or use Start next)"; return; }
  const overrides = {};
  for (const [key, el] of [["length_mm", "in-length"], ["height_mm", "in-height"], ["spacing_mm", "in-spacing"], ["beams", "in-beams"]]) { const v = num(el); if (v !== null) overrides[key] = v; }
  control("plot/start", { plot_id: id, overrides });
};
$("btn-start-next").onclick = () => control("plot/next", {});
$("btn-next").onclick = () => control("plot/next", {});
$("btn-end").onclick = () => control("plot/end", {});
$("btn-tare").onclick = () => {
  const during = openPlot && !openPlot.ended ? openPlot : lastStatus && lastStatus.open_plot;
  if (during && !window.confirm("A plot is open (" + during.plot_id + "). Tare the load cell now?")) return;
  control("tare", {});
};

// -- history ------------------------------------------------------------------------------
function today() { return new Date().toISOString().slice(0, 10); }
async function loadHistory() {
  const url = $("all-days").checked ? "/api/plots" : "/api/plots?day=" + today();
  try {
    const r = await fetch(withToken(url), { credentials: "omit", cache: "no-store" });
    if (r.ok) { historyRows = await r.json(); renderHistory(); }
  } catch (err) { /* the stream's connection note says it */ }
}
function renderHistory() {
  const q = $("filter").value.trim().toLowerCase();
  const rows = historyRows.filter((r) => !q || Object.values(r).some((v) => String(v).toLowerCase().includes(q)));
  const th = document.querySelector(`#history th[data-key="${sortKey}"]`);
  const numeric = th && th.dataset.num;
  rows.sort((a, b) => {
    const x = a[sortKey] ?? "", y = b[sortKey] ?? "";
    const c = numeric ? (parseFloat(x || "-Infinity") - parseFloat(y || "-Infinity")) : String(x).localeCompare(String(y));
    return c * sortDir;
  });
  const tb = $("history").querySelector("tbody"); tb.innerHTML = "";
  for (const r of rows) {
    const tr = document.createElement("tr");
    tr.dataset.plotId = r.plot_id; tr.dataset.startTime = r.start_time;
    tr.className = !r.ei_n_mm2 ? "failed" : r.flags ? "doubtful" : "good";
    const cells = [r.plot_id, (r.start_time || "").slice(11, 19), r.beams, r.m, r.fx_peak_n, r.ei_n_mm2 ? Math.round(+r.ei_n_mm2).toLocaleString("en-US") : "–", r.model, (r.flags || "").split(";").filter(Boolean).map(flagText).join("; ")];
    for (const c of cells) { const td = document.createElement("td"); td.textContent = c ?? ""; tr.appendChild(td); }
    tr.onclick = () => openHistory(r);
    tb.appendChild(tr);
  }
  $("history-count").textContent = rows.length + " of " + historyRows.length + " plots";
  document.querySelectorAll("#history th").forEach((h) => h.classList.toggle("sorted", h.dataset.key === sortKey));
}
async function openHistory(row) {
  $("h-plot").textContent = row.plot_id; $("h-note").textContent = "loading…";
  document.querySelectorAll("#history tbody tr").forEach((tr) => tr.classList.toggle("selected", tr.dataset.plotId === row.plot_id && tr.dataset.startTime === row.start_time));
  const url = "/api/plot/trace?plot_id=" + encodeURIComponent(row.plot_id) + "&start_time=" + encodeURIComponent(row.start_time);
  try {
    const r = await fetch(withToken(url), { credentials: "omit", cache: "no-store" });
    const d = await r.json();
    if (!r.ok) { $("h-note").textContent = d.error || "not found"; return; }
    past.clear(); past.setTrace(d.x, d.f); past.setPeaks(d.peaks); past.setModel(d.model_curve);
    $("h-note").textContent = d.samples + " samples, " + d.peaks.x.length + " peaks, " + d.verdict;
  } catch (err) { $("h-note").textContent = "could not load: " + err; }
}
document.querySelectorAll("#history th").forEach((th) => { th.onclick = () => { if (sortKey === th.dataset.key) sortDir = -sortDir; else { sortKey = th.dataset.key; sortDir = 1; } renderHistory(); }; });
$("filter").oninput = renderHistory;
$("all-days").onchange = loadHistory;

connect();
loadHistory();
setInterval(loadHistory, 30000);
requestAnimationFrame(frame);
