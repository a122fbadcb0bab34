// The replay player: one HTML page, our own canvas script, the replay data embedded as JSON.
// Test hook: `replay.html#frame=N` presses the step-forward button N times after loading; the
// page always writes what it drew last into <pre id="status"> as JSON (frame, units drawn,
// script errors), which headless Chromium's --dump-dom can read.
#include <string>

#include "apps/render/replay.h"

namespace matgat::render {
namespace {

const char* kHead = R"HTML(<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>)HTML";

const char* kStyle = R"HTML(</title>
<style>
body { background:#111; color:#ddd; font:14px sans-serif; margin:12px; }
#wrap { display:flex; gap:16px; align-items:flex-start; }
canvas { background:#000; border:1px solid #333; }
#panel { min-width:260px; }
button, select { margin:2px; }
#hud { white-space:pre; font-family:monospace; margin-top:8px; }
#status { font-size:11px; color:#777; white-space:pre-wrap; word-break:break-all; max-width:280px; }
.legend span { display:inline-block; width:10px; height:10px; margin-right:4px; }
</style></head><body>
<div id="wrap"><canvas id="map" width="640" height="640"></canvas>
<div id="panel">
<div id="title"></div>
<div><button id="back" title="step back">&#9664;&#9664;</button><button id="play">play</button><button id="fwd" title="step forward">&#9654;&#9654;</button>
<select id="speed"><option value="1">1 fps</option><option value="4" selected>4 fps</option><option value="10">10 fps</option><option value="30">30 fps</option></select></div>
<div><input id="scrub" type="range" min="0" value="0" style="width:250px"></div>
<div><label><input id="graph" type="checkbox"> agent graph (the CSR edges the model saw)</label></div>
<div id="hud"></div>
<div class="legend"><span style="background:#3b82f6"></span>agents <span style="background:#ef4444"></span>enemies
<span style="background:#facc15"></span>volley <span style="background:#4ade80"></span>heal
<span style="background:#6b7280"></span>dead <span style="background:#fb923c"></span>killed this step</div>
<pre id="status"></pre>
</div></div>
<script type="application/json" id="replay-data">)HTML";

const char* kScript = R"HTML(</script>
<script>
"use strict";
var errors = 0;
window.addEventListener("error", function () { errors++; writeStatus(); });
var R = JSON.parse(document.getElementById("replay-data").textContent);
var cv = document.getElementById("map"), g = cv.getContext("2d");
var S = cv.width / R.size;               // pixels per cell
var cur = 0, timer = null, drawn = {units: 0, allies: 0, enemies: 0};
var scrub = document.getElementById("scrub");
scrub.max = R.frames.length - 1;
document.getElementById("title").textContent = "map " + R.map + " \u2014 policy " + R.policy + ", seed " + R.seed;

function px(x) { return x / 100 * S; }
function py(y) { return cv.height - y / 100 * S; }   // map y grows upward

function drawTerrain() {
  var colours = ["#1d2b1d", "#2f4a2a", "#56703a"];
  for (var c = 0; c < R.size * R.size; c++) {
    var i = c % R.size, j = Math.floor(c / R.size);
    g.fillStyle = R.pathable[c] ? colours[Math.min(R.levels[c], 2)] : "#050505";
    g.fillRect(i * S, cv.height - (j + 1) * S, S, S);
  }
  // cliffs: edges between cells of different level
  g.strokeStyle = "#c9b26b"; g.lineWidth = 2; g.beginPath();
  for (var c2 = 0; c2 < R.size * R.size; c2++) {
    var x = c2 % R.size, y = Math.floor(c2 / R.size);
    if (x + 1 < R.size && R.levels[c2] !== R.levels[c2 + 1]) { g.moveTo((x + 1) * S, cv.height - y * S); g.lineTo((x + 1) * S, cv.height - (y + 1) * S); }
    if (y + 1 < R.size && R.levels[c2] !== R.levels[c2 + R.size]) { g.moveTo(x * S, cv.height - (y + 1) * S); g.lineTo((x + 1) * S, cv.height - (y + 1) * S); }
  }
  g.stroke();
  // spawn points
  g.strokeStyle = "#999"; g.lineWidth = 1;
  R.spawns.forEach(function (p) {
    var sx = p[0] * S, sy = cv.height - p[1] * S;
    g.beginPath(); g.moveTo(sx - 6, sy); g.lineTo(sx + 6, sy); g.moveTo(sx, sy - 6); g.lineTo(sx, sy + 6); g.stroke();
  });
}

function outcomeOf(f) {
  var last = (cur + 1 >= R.frames.length) || R.frames[cur + 1].ep !== f.ep;
  if (!last) return "";
  for (var k = 0; k < R.outcomes.length; k++)
    if (R.outcomes[k].ep === f.ep) return "\noutcome   " + R.outcomes[k].outcome + " (return " + R.outcomes[k]["return"].toFixed(2) + ")";
  return "\noutcome   (episode not finished)";
}

function draw() {
  var f = R.frames[cur];
  g.clearRect(0, 0, cv.width, cv.height);
  drawTerrain();
  if (document.getElementById("graph").checked) {
    g.strokeStyle = "rgba(255,255,255,0.55)"; g.lineWidth = 1; g.beginPath();
    f.edges.forEach(function (e) { g.moveTo(px(f.x[e[0]]), py(f.y[e[0]])); g.lineTo(px(f.x[e[1]]), py(f.y[e[1]])); });
    g.stroke();
  }
  drawn = {units: 0, allies: 0, enemies: 0, dead: 0, killed: 0};
  // the dead: a grey cross where they fell, orange on the step they died
  var prev = cur > 0 && R.frames[cur - 1].ep === f.ep ? R.frames[cur - 1] : null;
  R.units.forEach(function (u, k) {
    if (f.hp[k] > 0) return;
    var just = prev !== null && prev.hp[k] > 0, x = px(f.x[k]), y = py(f.y[k]), d = just ? 7 : 4;
    g.strokeStyle = just ? "#fb923c" : "#6b7280"; g.lineWidth = just ? 3 : 2; g.beginPath();
    g.moveTo(x - d, y - d); g.lineTo(x + d, y + d); g.moveTo(x + d, y - d); g.lineTo(x - d, y + d); g.stroke();
    drawn.dead++; if (just) drawn.killed++;
  });
  R.units.forEach(function (u, k) {
    if (f.hp[k] <= 0) return;
    var x = px(f.x[k]), y = py(f.y[k]), r = Math.max(3, u.radius * S);
    g.fillStyle = u.side === 0 ? "#3b82f6" : "#ef4444";
    g.beginPath(); g.arc(x, y, r, 0, 2 * Math.PI); g.fill();
    g.fillStyle = "#fff"; g.font = "bold " + Math.max(9, r) + "px sans-serif"; g.textAlign = "center"; g.textBaseline = "middle";
    g.fillText(u.letter, x, y);
    var w = Math.max(14, 2 * r);
    g.fillStyle = "#400"; g.fillRect(x - w / 2, y - r - 6, w, 3);
    g.fillStyle = "#4ade80"; g.fillRect(x - w / 2, y - r - 6, w * f.hp[k] / u.hp_max, 3);
    if (u.shield_max > 0) { g.fillStyle = "#22d3ee"; g.fillRect(x - w / 2, y - r - 10, w * f.sh[k] / u.shield_max, 3); }
    drawn.units++; if (u.side === 0) drawn.allies++; else drawn.enemies++;
  });
  g.lineWidth = 2;
  f.fire.forEach(function (p) {
    g.strokeStyle = "#facc15"; g.beginPath(); g.moveTo(px(f.x[p[0]]), py(f.y[p[0]])); g.lineTo(px(f.x[p[1]]), py(f.y[p[1]])); g.stroke();
  });
  g.setLineDash([4, 3]);
  f.heal.forEach(function (p) {
    g.strokeStyle = "#4ade80"; g.beginPath(); g.moveTo(px(f.x[p[0]]), py(f.y[p[0]])); g.lineTo(px(f.x[p[1]]), py(f.y[p[1]])); g.stroke();
  });
  g.setLineDash([]);
  document.getElementById("hud").textContent =
    "frame     " + cur + " / " + (R.frames.length - 1) + "\nepisode   " + f.ep + "\nstep      " + f.t +
    "\nreward    " + f.r.toFixed(3) + "\nreturn    " + f.ret.toFixed(3) + "\nalive     " + drawn.allies + " agents, " + drawn.enemies + " enemies\ndead      " + drawn.dead +
    (f.end ? "\nfinal frame" : "") + outcomeOf(f);
  scrub.value = cur;
  writeStatus();
}

function writeStatus() {
  var f = (R && R.frames[cur]) || {};
  document.getElementById("status").textContent = JSON.stringify({frame: cur, units_drawn: drawn.units,
    allies_drawn: drawn.allies, enemies_drawn: drawn.enemies, dead_drawn: drawn.dead, killed_drawn: drawn.killed,
    terminal: f.end === 1, outcome: f.ep === undefined ? "" : outcomeOf(f).replace(/^\noutcome +/, ""), errors: errors});
}
function go(k) { cur = Math.max(0, Math.min(R.frames.length - 1, k)); draw(); }
function stop() { if (timer) { clearInterval(timer); timer = null; document.getElementById("play").textContent = "play"; } }
function play() {
  stop();
  document.getElementById("play").textContent = "pause";
  timer = setInterval(function () { if (cur + 1 >= R.frames.length) stop(); else go(cur + 1); },
                      1000 / Number(document.getElementById("speed").value));
}
document.getElementById("fwd").onclick = function () { stop(); go(cur + 1); };
document.getElementById("back").onclick = function () { stop(); go(cur - 1); };
document.getElementById("play").onclick = function () { if (timer) stop(); else play(); };
document.getElementById("speed").onchange = function () { if (timer) play(); };
document.getElementById("graph").onchange = draw;
scrub.oninput = function () { stop(); go(Number(scrub.value)); };
document.addEventListener("keydown", function (e) {
  if (e.key === "ArrowRight") document.getElementById("fwd").click();
  if (e.key === "ArrowLeft") document.getElementById("back").click();
  if (e.key === " ") document.getElementById("play").click();
});
go(0);
// Test hook: #frame=N[&graph=1] steps forward N times through the button.
var m = /frame=(\d+)/.exec(location.hash);
if (/graph=1/.test(location.hash)) { document.getElementById("graph").checked = true; draw(); }
if (m) for (var n = 0; n < Number(m[1]); n++) document.getElementById("fwd").click();
</script></body></html>
)HTML";

// Keeps "</script>" out of the embedded JSON ("\/" is a valid JSON escape for "/").
std::string escape_script_close(const std::string& json) {
  std::string out;
  out.reserve(json.size());
  for (size_t i = 0; i < json.size(); ++i) {
    if (json[i] == '<' && i + 1 < json.size() && json[i + 1] == '/') {
      out += "<\\/";
      ++i;
    } else {
      out += json[i];
    }
  }
  return out;
}

std::string escape_html(const std::string& s) {
  std::string out;
  for (char c : s) {
    if (c == '<') out += "&lt;";
    else if (c == '>') out += "&gt;";
    else if (c == '&') out += "&amp;";
    else out += c;
  }
  return out;
}

}  // namespace

std::string replay_page(const std::string& title, const std::string& json) {
  return std::string(kHead) + escape_html(title) + kStyle + escape_script_close(json) + kScript;
}

}  // namespace matgat::render
