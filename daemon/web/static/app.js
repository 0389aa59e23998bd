// The operator's page: one live stream (server-sent events) for the trace, results and status;
// controls are POSTs with a JSON body and, where the daemon asks for one, the bearer token.
// The token comes from this page's own URL (?token=...) and is kept in memory only: no cookie.
// Status fields a daemon may not have yet (live force, zero offset, tare due, device check) and
// the calibration route are shown only where the daemon has them.
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token");
const $ = (id) => document.getElementById(id);
const live = new TraceChart($("trace"));
const past = new TraceChart($("history-trace"));
const stats = { updates: 0, draws: 0, latencies_ms: [], last_latency_ms: null };
window.stemflexStats = stats;
let openPlot = null, pendingLatency = null, lastStatus = null, lastCard = null, connected = false;
let historyRows = [], sortKey = "start_time", sortDir = -1;

function withToken(url) { return TOKEN ? url + (url.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(TOKEN) : url; }
$("csv-link").href = withToken("/api/plots.csv");

// -- time: the browser's local time, always with its zone ---------------------------------
const TIME_FORMAT = { hour: "2-digit", minute: "2-digit", second: "2-digit", hour12: false, timeZoneName: "short" };
function localTime(ms) { return ms ? new Date(ms).toLocaleTimeString("en-GB", TIME_FORMAT) : "–"; }
function zoneName() { const p = new Intl.DateTimeFormat("en-GB", { timeZoneName: "short" }).formatToParts(new Date()); const z = p.find((x) => x.type === "timeZoneName"); return z ? z.value : ""; }
$("zone-label").textContent = "(" + zoneName() + ")";

// -- live stream --------------------------------------------------------------------------
function connect() {
  const es = new EventSource(withToken("/api/live"));
  es.onopen = () => { connected = true; $("conn").textContent = "live"; $("conn").className = "conn ok"; nextStep(); };
  es.onerror = () => { connected = false; $("conn").textContent = "no connection to the daemon"; $("conn").className = "conn bad"; nextStep(); };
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
    if (p.event === "start") { live.clear(); showPlot(p); setLegend(null); }
    else if (openPlot && p.plot_id === openPlot.plot_id) plotEnded(p.reason);
  });
  es.addEventListener("result", (e) => { showResult(JSON.parse(e.data), true); loadHistory(); });
  es.addEventListener("status", (e) => showStatus(JSON.parse(e.data)));
}

const END_REASON = { command: "End pressed", idle: "the bar stood still", next: "next plot started", interrupted: "daemon stopped", source_lost: "device lost", max_duration: "open too long" };
function plotEnded(reason) {
  openPlot.ended = true;
  const why = END_REASON[reason] || reason || "";
  $("trace-note").textContent = "ended" + (why ? " (" + why + ")" : "");
  $("plot-state").textContent = "ended"; $("plot-state").className = "chip ended";
  $("elapsed").textContent = "ended";
  // a control's answer ("started W-101") must not stay once that plot is over
  const msg = $("message");
  msg.className = "message"; msg.textContent = openPlot.plot_id + " ended" + (why ? " (" + why + ")" : "");
  nextStep();
}

function showPlot(p) {
  openPlot = { plot_id: p.plot_id, start_wall_ns: p.start_wall_ns, ended: !!p.ended, geometry: p.geometry || {} };
  $("plot-id").textContent = p.plot_id;
  $("plot-state").textContent = p.ended ? "ended" : "open since " + localTime(p.start_wall_ns / 1e6);
  $("plot-state").className = "chip " + (p.ended ? "ended" : "open");
  const g = openPlot.geometry;
  live.xHint = g.spacing_mm && g.beams ? g.spacing_mm * g.beams + (g.length_mm || 0) * 0.6 : 0;
  $("trace-note").textContent = p.ended ? "ended" : "";
  nextStep();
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
setInterval(() => { $("clock").textContent = localTime(Date.now()); }, 1000);
$("clock").textContent = localTime(Date.now());

// -- what the numbers are -----------------------------------------------------------------
// the flags' words and what to do about them: static/flags.js (FLAGS), the one table of both
function flagText(f) { return FLAGS[f] ? FLAGS[f].text : f.replace(/_/g, " "); }
// a flag the table lacks counts as one a new run can help with
function againHelps(f) { return !FLAGS[f] || !!FLAGS[f].again; }
// the advice with the result's own values in it, as plots.csv writes them ({bar_friction} -> 0.150)
function adviceText(f, r) { return FLAGS[f].advice.replace(/\{(\w+)\}/g, (_, key) => fixed(r[key] || 0, 3)); }
const VERDICT_TEXT = { good: "good", doubtful: "doubtful", failed: "failed" };
// the same words as `stemflex figure` (daemon/results/model_curve.py)
const MODEL_NAME = { prbm: "closed form (PRBM)", hifi: "exact mode (hifi)" };
const ESTIMATOR_NAME = { trace: "fitted to the whole trace", peaks: "from the first m peaks" };
function modelName(m) { return MODEL_NAME[m] || m || "–"; }
function estimatorName(e) { return ESTIMATOR_NAME[e] || e || "–"; }
function usedLabel(m, used, estimator) {
  const s = used !== 1 ? "s" : "";
  if (estimator === "trace") return m == null || used === m ? "the first m = " + used + " peak" + s + " (EI from the whole trace)" : "the first " + used + " peak" + s + " found, of m = " + m + " (EI from the whole trace)";
  if (m == null || used === m) return "the m = " + used + " peak" + s + " averaged";
  return used + " peak" + s + " averaged, standing for the m = " + m + " stems";
}
// as plots.csv writes a number: fixed decimals, no "-0.000" (daemon/results/plots_csv.format_float)
function fixed(v, digits) { const t = (+v).toFixed(digits); return +t === 0 ? (0).toFixed(digits) : t; }
function massesText(r) {
  if (!r.head_mass_g && !r.stem_mass_g) return "none declared (weightless stems)";
  return "head " + fixed(r.head_mass_g || 0, 3) + " g, stem " + fixed(r.stem_mass_g || 0, 3) + " g";
}
// the friction EI was solved with: the declared one, or the one fitted to the trace (plots.bar_friction_fit)
function frictionText(r) {
  const declared = fixed(r.bar_friction || 0, 3);
  if (r.bar_friction_fitted == null) return declared + " declared" + ((r.flags || []).includes("friction_unresolved") ? " (not fitted)" : "");
  const se = r.bar_friction_se != null && isFinite(r.bar_friction_se) ? " ± " + fixed(r.bar_friction_se, 3) : ", standard error unknown";
  const fit = "fitted " + fixed(r.bar_friction_fitted, 3) + se;
  if ((r.flags || []).includes("friction_unresolved")) return declared + " declared, used (" + fit + ": not told apart from EI)";
  return fit + ", EI solved at it (to 0.01); declared " + declared;
}
function newton(v, digits) { return v != null && isFinite(v) ? (+v).toFixed(digits ?? 2) + " N" : "–"; }

function setLegend(card) {
  const r = card ? card.result || {} : null;
  const mc = card ? card.model_curve : null;
  const used = card && card.peaks ? Math.min(card.peaks.used || 0, (card.peaks.x || []).length) : 0;
  $("lg-used").textContent = r ? usedLabel(r.m, used, r.estimator) : "the m peaks used (at plot end)";
  $("lg-model").textContent = mc && mc.x ? mc.label + ", EI " + Math.round(r.ei_n_mm2).toLocaleString("en-US") : mc && mc.error ? "no model curve: " + mc.error : "model curve (at plot end)";
}

function showResult(card, final) {
  lastCard = card;
  const r = card.result || {};
  const peaks = card.peaks || { x: [], f: [], used: 0 };
  const used = Math.min(peaks.used || 0, (peaks.x || []).length);
  $("result-card").dataset.verdict = card.verdict;
  $("result-card").dataset.attempt = r.attempt != null ? String(r.attempt) : "";
  $("verdict").textContent = VERDICT_TEXT[card.verdict] || card.verdict;
  $("result-plot").textContent = r.plot_id || "–";
  $("ei").textContent = r.ei_n_mm2 != null ? Math.round(r.ei_n_mm2).toLocaleString("en-US") : "no EI";
  $("r-model").textContent = modelName(r.model); $("r-model").dataset.model = r.model || "";
  const residual = r.estimator === "trace" && r.fit_residual != null ? " (residual " + (100 * r.fit_residual).toFixed(1) + " % of the peak)" : "";
  $("r-estimator").textContent = estimatorName(r.estimator) + residual; $("r-estimator").dataset.estimator = r.estimator || "";
  $("r-mu").textContent = r.m != null ? "m = " + r.m + " equal first peaks, u = " + r.u + " stems in contact" : "–";
  // the filled peaks whenever there are some (also where no EI came of them: Fx measured is their mean)
  $("r-used").textContent = r.ei_n_mm2 != null || used ? used + ": " + usedLabel(r.m, used, r.estimator) : "–"; $("r-used").dataset.used = String(used);
  const fs = (peaks.f || []).slice(0, used);
  $("r-fx-measured").textContent = fs.length ? newton(fs.reduce((a, b) => a + b, 0) / fs.length, 3) + ", mean of the " + fs.length + " filled peak" + (fs.length === 1 ? "" : "s") : "–";
  const mc = card.model_curve;
  const modelPeak = mc && mc.peak_f && mc.peak_f.length ? mc.peak_f[0] : r.estimator === "trace" ? r.fx_peak_n : null;
  $("r-fx").textContent = modelPeak != null ? newton(modelPeak, 3) + ", the model's first peak at this EI" : "–";
  $("r-peaks").textContent = (r.peaks_found ?? "–") + (r.beams ? " of " + r.beams + " stems" : "");
  $("r-masses").textContent = r.plot_id ? massesText(r) : "–";
  $("r-friction").textContent = r.plot_id ? frictionText(r) : "–";
  $("r-friction").dataset.fitted = r.bar_friction_fitted != null ? "1" : "";
  $("result-when").textContent = final && openPlot && r.plot_id === openPlot.plot_id && openPlot.start_wall_ns ? "started " + localTime(openPlot.start_wall_ns / 1e6) : "";
  const ul = $("r-flags"); ul.innerHTML = "";
  const flags = r.flags || [];
  if (!flags.length && card.verdict === "good") { const li = document.createElement("li"); li.textContent = "no doubt flagged"; li.className = "ok"; ul.appendChild(li); }
  for (const f of flags) { const li = document.createElement("li"); li.textContent = flagText(f); li.title = f; ul.appendChild(li); }
  if (r.error) { const li = document.createElement("li"); li.textContent = r.error; ul.appendChild(li); }
  for (const n of (mc && mc.notes) || []) { const li = document.createElement("li"); li.textContent = n; ul.appendChild(li); }
  if (final && openPlot && r.plot_id === openPlot.plot_id) {
    if (card.peaks) live.setPeaks(card.peaks);
    live.setModel(card.model_curve);
    setLegend(card);
  }
  nextStep();
}

// -- status -------------------------------------------------------------------------------
function bytes(n) { if (n == null) return "–"; const u = ["B", "kB", "MB", "GB", "TB"]; let i = 0; while (n >= 1000 && i < 4) { n /= 1000; i++; } return n.toFixed(i ? 1 : 0) + " " + u[i]; }
// a field at the top of the status or in its `daemon` part; undefined where the daemon has none
function field(s, key) { if (s && key in s) return s[key]; if (s && s.daemon && key in s.daemon) return s.daemon[key]; return undefined; }

function showStatus(s) {
  lastStatus = s;
  const w = $("warnings");
  w.innerHTML = "";
  const texts = [...(s.warnings || [])];
  const deviceOk = field(s, "device_ok"), deviceMessage = field(s, "device_message");
  if (deviceOk === false) texts.unshift("CHECK THE DEVICE: " + (deviceMessage || "no device answers"));
  if (field(s, "tare_due") === true) texts.push("TARE DUE: the load cell's zero has moved; tare with the bar free of stems");
  for (const text of texts) { const d = document.createElement("div"); d.textContent = text; w.appendChild(d); }
  w.hidden = !texts.length;
  const force = field(s, "live_force_n");
  $("live-force-box").hidden = force === undefined;
  $("live-force").textContent = force == null ? "no reading" : newton(force, 2);
  const zero = field(s, "zero_offset_n");
  $("zero-row").hidden = zero === undefined;
  $("zero-offset").textContent = zero == null ? "–" : newton(zero, 3);
  const check = $("device-check");
  check.hidden = deviceOk !== false;
  check.textContent = deviceOk === false ? "check: " + (deviceMessage || "no device answers") : "";
  const op = s.open_plot;
  if (op && (!openPlot || openPlot.plot_id !== op.plot_id || openPlot.ended)) showPlot({ plot_id: op.plot_id, start_wall_ns: op.start_wall_ns, geometry: op.geometry });
  if (!op) {
    if (openPlot && !openPlot.ended) plotEnded("");
    if (!openPlot) { $("plot-id").textContent = "none open"; $("plot-state").textContent = "idle"; $("plot-state").className = "chip"; $("elapsed").textContent = "–"; }
  }
  const plan = s.plan;
  $("plan-current").textContent = plan ? (plan.current || "–") : "no plan";
  $("plan-next").textContent = plan ? (plan.next || "none (plan done)") : "–";
  $("plan-n").textContent = plan ? plan.index + " of " + plan.total : "–";
  $("plan-pos").textContent = plan ? plan.index + " of " + plan.total : "–";
  $("btn-start-next").disabled = $("btn-next").disabled = !plan || !plan.next;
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
  showFitDefault(s);
  const wd = s.watchdog || {};
  $("watchdog").textContent = wd.healthy ? "watchdog ok" : "watchdog: " + (wd.problem || "unhealthy");
  $("watchdog").className = "badge " + (wd.healthy ? "ok" : "bad");
  nextStep();
}

// -- what next: one sentence for the operator, the most pressing first ---------------------
function nextStep() {
  const el = $("next-step");
  const s = lastStatus || {};
  const plan = s.plan;
  const next = plan && plan.next;
  const say = (kind, text, again) => { el.dataset.kind = kind; el.dataset.again = again ? "1" : ""; el.textContent = text; };
  if (!connected) return say("bad", "No connection to the daemon: check that stemflex runs and the tablet is on the cart's network.");
  if (field(s, "device_ok") === false) return say("bad", "Check the device: " + (field(s, "device_message") || "no device answers") + ". No plot until it answers.");
  if ((s.warnings || []).length) return say("bad", "Read the red warning above first: " + s.warnings[0]);
  if (openPlot && !openPlot.ended) return say("run", "Plot " + openPlot.plot_id + " is open: drive the bar through the row. It ends by itself when the bar stands still, or press End.");
  if (field(s, "tare_due") === true) return say("warn", "Tare due: with the bar free of stems and still, press Tare, then start the next plot.");
  const r = lastCard && lastCard.result;
  const thenNext = next ? "Next: " + next + ": bring the bar to the row's start, then press Start next." : plan ? "The plan is done." : "Next: type the next plot's id and press Start.";
  if (r && openPlot && r.plot_id === openPlot.plot_id) {
    return say(...resultStep(lastCard, thenNext));
  }
  if (openPlot && openPlot.ended) return say("idle", openPlot.plot_id + " ended; its result comes in a moment.");
  return say("idle", thenNext);
}

// after a result: [kind, sentence, whether it says to measure again]. Measuring again is said only
// where a flag is one a new run can help with (FLAGS[f].again; a failed plot without flags too); the
// other flags' advice (what helps where the same start again gives the same) is said beside it
function resultStep(card, thenNext) {
  const r = card.result || {}, flags = r.flags || [], id = r.plot_id;
  if (card.verdict === "good") return ["ok", id + " is good. " + thenNext, false];
  const failed = card.verdict === "failed";
  const again = flags.some(againHelps) || (failed && !flags.length);
  const covered = (f) => (FLAGS[f].covered_by || []).some((g) => flags.includes(g));
  const advice = flags.filter((f) => !againHelps(f) && !covered(f)).map((f) => adviceText(f, r));
  const what = failed ? id + " failed (" + (r.error || flags.map(flagText)[0] || "no EI") + ")"
    : id + " is doubtful (" + flags.map(flagText).join("; ") + ")";
  const todo = again ? [failed ? "measure it again (type " + id + ", tick measure again, Start), or go on" : "measure it again if the row was disturbed"] : [];
  return [failed ? "bad" : "warn", what + ": " + [...todo, ...advice].join("; ") + ". " + thenNext, again];
}

// -- controls -----------------------------------------------------------------------------
async function control(path, body) {
  const headers = { "Content-Type": "application/json" };
  if (TOKEN) headers["Authorization"] = "Bearer " + TOKEN;
  const msg = $("message");
  msg.className = "message"; msg.textContent = "…";
  try {
    const r = await fetch("/api/" + path, { method: "POST", headers, body: JSON.stringify(body || {}), credentials: "omit", cache: "no-store" });
    let reply = null;
    try { reply = await r.json(); } catch (err) { reply = { ok: false, error: "this daemon has no /api/" + path + " (" + r.status + ")" }; }
    if (reply.ok) { msg.className = "message ok"; msg.textContent = describe(path, reply.result || {}); }
    else { msg.className = "message bad"; msg.textContent = "refused: " + (reply.error || ("HTTP " + r.status)); }
    return reply;
  } catch (err) { msg.className = "message bad"; msg.textContent = "no answer from the daemon: " + err; return null; }
}
function describe(path, r) {
  const parts = [];
  if (r.ended) parts.push("ended " + r.ended);
  if (r.started) parts.push("started " + r.started);
  else if (path === "plot/next") parts.push("plan done");
  if (r.tared) parts.push("tared");
  if (path === "calibrate") parts.push("calibrated" + (r.scale != null ? " (scale " + r.scale + ")" : ""));
  if (r.plan && r.plan.total) parts.push("(plan: " + r.plan.index + " of " + r.plan.total + ")");
  return parts.join(", ") || "done";
}
function num(id) { const v = $(id).value.trim(); return v === "" ? null : Number(v); }
const START_FIELDS = [
  ["length_mm", "in-length"], ["height_mm", "in-height"], ["spacing_mm", "in-spacing"], ["beams", "in-beams"],
  ["head_mass_g", "in-head-mass"], ["stem_mass_g", "in-stem-mass"], ["bar_friction", "in-bar-friction"],
];
$("btn-start").onclick = () => {
  const id = $("in-plot-id").value.trim();
  if (!id) { $("message").className = "message bad"; $("message").textContent = "enter a plot id (or use Start next)"; return; }
  const body = { plot_id: id };
  for (const [key, el] of START_FIELDS) { const v = num(el); if (v !== null) body[key] = v; }
  const fit = $("in-friction-fit").checked;
  if (fit !== fitDefault) body.bar_friction_fit = fit ? 1 : 0;  // else plots.bar_friction_fit applies
  // an id with a row is refused unless asked as a re-measure (its row's attempt: 2, 3, ...); the
  // box asks it for this start only, so a later id typed twice by mistake is refused again
  if ($("in-remeasure").checked) body.remeasure = true;
  control("plot/start", body).then((reply) => { if (reply && reply.ok) $("in-remeasure").checked = false; });
};
// the friction fit box shows the settings' plots.bar_friction_fit until the operator changes it;
// a daemon that does not report it: off (a tick asks for the fit, nothing else is sent)
let fitDefault = false, fitTouched = false;
$("in-friction-fit").onchange = () => { fitTouched = true; };
function showFitDefault(s) {
  const d = field(s, "bar_friction_fit_default");
  $("fit-default").textContent = d === undefined ? "" : "settings: " + (d ? "on" : "off");
  fitDefault = !!d;
  if (!fitTouched) $("in-friction-fit").checked = fitDefault;
}
$("btn-start-next").onclick = () => control("plot/next", {});
$("btn-next").onclick = () => control("plot/next", {});
$("btn-end").onclick = () => control("plot/end", {});
$("btn-tare").onclick = () => {
  const during = openPlot && !openPlot.ended ? openPlot : lastStatus && lastStatus.open_plot;
  if (during && !window.confirm("A plot is open (" + during.plot_id + "). Tare the load cell now?")) return;
  control("tare", {});
};
$("btn-calibrate").onclick = () => {
  const g = num("in-known-mass");
  if (g === null || !(g > 0)) { $("message").className = "message bad"; $("message").textContent = "enter the known mass in grams (more than 0)"; return; }
  control("calibrate", { known_mass_g: g });
};
// the calibration form only where the daemon has the route (a POST route answers GET with 405)
fetch("/api/calibrate", { method: "GET", credentials: "omit", cache: "no-store" }).then((r) => { $("calibrate").hidden = r.status === 404; }).catch(() => {});

// -- history ------------------------------------------------------------------------------
function today() { return new Date().toISOString().slice(0, 10); }
async function loadHistory() {
  const url = $("all-days").checked ? "/api/plots" : "/api/plots?day=" + today();
  try {
    const r = await fetch(withToken(url), { credentials: "omit", cache: "no-store" });
    if (r.ok) { historyRows = await r.json(); renderHistory(); }
  } catch (err) { /* the stream's connection note says it */ }
}
function fxCell(r) {
  if (!r.fx_peak_n) return "–";
  return (+r.fx_peak_n).toFixed(2) + (r.estimator === "trace" ? " model" : " mean");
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
    const flags = (r.flags || "").split(";").filter(Boolean);
    const start = r.start_time ? Date.parse(r.start_time) : NaN;
    const cells = [
      [r.plot_id, "c-id"], [r.ei_n_mm2 ? Math.round(+r.ei_n_mm2).toLocaleString("en-US") : "–", "c-ei"],
      [isFinite(start) ? localTime(start) : r.start_time, "c-start"], [r.beams, ""], [r.m, ""], [fxCell(r), ""],
      [r.model, ""], [flags.length ? flags.map(flagText).join("; ") : "none", "c-flags"],
    ];
    for (const [c, cls] of cells) {
      const td = document.createElement("td"); if (cls) td.className = cls;
      if (cls === "c-flags") { const d = document.createElement("div"); d.className = "clamp"; d.textContent = c; td.appendChild(d); }
      else td.textContent = c ?? "";
      tr.appendChild(td);
    }
    if (flags.length) tr.lastChild.title = flags.map(flagText).join("\n");
    tr.onclick = () => openHistory(r);
    tb.appendChild(tr);
  }
  $("history-count").textContent = rows.length + " of " + historyRows.length + " plots";
  document.querySelectorAll("#history th").forEach((h) => h.classList.toggle("sorted", h.dataset.key === sortKey));
}
async function openHistory(row) {
  $("h-plot").textContent = row.plot_id; $("h-note").textContent = "loading…";
  const flags = (row.flags || "").split(";").filter(Boolean);
  $("h-flags").textContent = flags.length ? "flags: " + flags.map(flagText).join("; ") : "";
  document.querySelectorAll("#history tbody tr").forEach((tr) => tr.classList.toggle("selected", tr.dataset.plotId === row.plot_id && tr.dataset.startTime === row.start_time));
  const url = "/api/plot/trace?plot_id=" + encodeURIComponent(row.plot_id) + "&start_time=" + encodeURIComponent(row.start_time);
  try {
    const r = await fetch(withToken(url), { credentials: "omit", cache: "no-store" });
    const d = await r.json();
    if (!r.ok) { $("h-note").textContent = d.error || "not found"; return; }
    past.clear(); past.setTrace(d.x, d.f); past.setPeaks(d.peaks); past.setModel(d.model_curve);
    const mc = d.model_curve;
    $("h-note").textContent = d.samples + " samples, " + d.peaks.x.length + " peaks, " + d.verdict + (mc && mc.label ? "; " + mc.label : "");
  } catch (err) { $("h-note").textContent = "could not load: " + err; }
}
document.querySelectorAll("#history th").forEach((th) => { th.onclick = () => { if (sortKey === th.dataset.key) sortDir = -sortDir; else { sortKey = th.dataset.key; sortDir = 1; } renderHistory(); }; });
$("filter").oninput = renderHistory;
$("all-days").onchange = loadHistory;

window.addEventListener("resize", () => { live.dirty = true; past.dirty = true; });
connect();
loadHistory();
setInterval(loadHistory, 30000);
requestAnimationFrame(frame);
nextStep();
