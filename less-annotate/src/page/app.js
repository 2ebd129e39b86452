// The less annotation page: one fused, pre-segmented sub-sequence drawn with plain WebGL, a component picked
// by a click or by n/p, one click per class present in it (the LESS rule), every click saved by the server
// before the page shows it as saved.
'use strict';

const TOKEN = new URLSearchParams(location.search).get('token');
const HEADERS = TOKEN ? { 'x-less-token': TOKEN } : {};
const NONE = 0xffffffff; // a point outside every component
const CLASS_KEYS = '1234567890qwertyuio';

const S = {
  session: null, sub: null, j: -1,
  n: 0, xyz: null, comp: null, nComp: 0,
  centroid: null, clicks: [], compClasses: new Map(),
  selected: -1, pending: -1,
  saving: false, error: null, loadMs: 0, timeBase: 0, timeAt: 0,
};

async function api(path, opts = {}) {
  const r = await fetch(path, { ...opts, headers: { ...HEADERS, ...(opts.headers || {}) } });
  if (!r.ok) throw new Error(`${r.status}: ${await r.text()}`);
  return r;
}

function status(text, kind) {
  const el = document.getElementById('status');
  el.textContent = text;
  el.className = kind || '';
}

// ---- WebGL ----
const canvas = document.getElementById('view');
const gl = canvas.getContext('webgl', { antialias: false, preserveDrawingBuffer: true });
let prog = null, buf = {}, overlay = { n: 0 };

function shader(type, src) {
  const s = gl.createShader(type);
  gl.shaderSource(s, src);
  gl.compileShader(s);
  if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
  return s;
}

function initGl() {
  if (!gl) throw new Error('this browser gives no WebGL context');
  prog = gl.createProgram();
  gl.attachShader(prog, shader(gl.VERTEX_SHADER,
    'attribute vec3 pos; attribute vec3 col; uniform mat4 mvp; uniform float size;' +
    'varying vec3 v; void main() { gl_Position = mvp * vec4(pos, 1.0); gl_PointSize = size; v = col; }'));
  gl.attachShader(prog, shader(gl.FRAGMENT_SHADER,
    'precision mediump float; varying vec3 v; void main() { gl_FragColor = vec4(v, 1.0); }'));
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(prog));
  for (const k of ['pos', 'col', 'opos', 'ocol']) buf[k] = gl.createBuffer();
  gl.enable(gl.DEPTH_TEST);
}

// ---- camera: orbit around a target, z up (the LiDAR frame) ----
const cam = { target: [0, 0, 0], dist: 60, yaw: -Math.PI / 2, pitch: 0.9 };

function mvp() {
  const w = canvas.width, h = canvas.height;
  const cp = Math.cos(cam.pitch);
  const eye = [cam.target[0] + cam.dist * cp * Math.cos(cam.yaw), cam.target[1] + cam.dist * cp * Math.sin(cam.yaw), cam.target[2] + cam.dist * Math.sin(cam.pitch)];
  const f = norm(sub3(cam.target, eye));
  const r = norm(cross(f, [0, 0, 1]));
  const u = cross(r, f);
  const view = [r[0], u[0], -f[0], 0, r[1], u[1], -f[1], 0, r[2], u[2], -f[2], 0, -dot(r, eye), -dot(u, eye), dot(f, eye), 1];
  const near = 0.1, far = 3000, t = 1 / Math.tan(Math.PI / 6), a = w / Math.max(h, 1);
  const proj = [t / a, 0, 0, 0, 0, t, 0, 0, 0, 0, (far + near) / (near - far), -1, 0, 0, (2 * far * near) / (near - far), 0];
  return mul(proj, view);
}
const sub3 = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = (a) => { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; };
function mul(a, b) { // column-major 4x4
  const o = new Array(16).fill(0);
  for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) for (let k = 0; k < 4; k++) o[c * 4 + r] += a[k * 4 + r] * b[c * 4 + k];
  return o;
}

function draw() {
  if (!gl || !S.n) return;
  const dpr = window.devicePixelRatio || 1;
  const w = Math.round(canvas.clientWidth * dpr), h = Math.round(canvas.clientHeight * dpr);
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  gl.viewport(0, 0, w, h);
  gl.clearColor(0.07, 0.07, 0.07, 1);
  gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
  gl.useProgram(prog);
  gl.uniformMatrix4fv(gl.getUniformLocation(prog, 'mvp'), false, new Float32Array(mvp()));
  const pos = gl.getAttribLocation(prog, 'pos'), col = gl.getAttribLocation(prog, 'col');
  const pass = (pb, cb, n, size) => {
    gl.uniform1f(gl.getUniformLocation(prog, 'size'), size * dpr);
    gl.bindBuffer(gl.ARRAY_BUFFER, pb); gl.enableVertexAttribArray(pos); gl.vertexAttribPointer(pos, 3, gl.FLOAT, false, 0, 0);
    gl.bindBuffer(gl.ARRAY_BUFFER, cb); gl.enableVertexAttribArray(col); gl.vertexAttribPointer(col, 3, gl.UNSIGNED_BYTE, true, 0, 0);
    gl.drawArrays(gl.POINTS, 0, n);
  };
  pass(buf.pos, buf.col, S.n, 2);
  if (overlay.n) pass(buf.opos, buf.ocol, overlay.n, 9);
}
let drawQueued = false;
function redraw() { if (!drawQueued) { drawQueued = true; requestAnimationFrame(() => { drawQueued = false; draw(); }); } }

// ---- colours ----
function compRgb(c) { // a stable colour per component id, kept away from black and white
  let h = (c * 2654435761) >>> 0;
  return [80 + (h & 0x7f), 80 + ((h >>> 8) & 0x7f), 80 + ((h >>> 16) & 0x7f)];
}
function classRgb(k) { return S.session.classes[k - 1].rgb; }

function recolour() {
  S.compClasses = new Map();
  for (const c of S.clicks) {
    if (c.component === null) continue;
    if (!S.compClasses.has(c.component)) S.compClasses.set(c.component, []);
    S.compClasses.get(c.component).push(c.class);
  }
  const colours = new Uint8Array(S.n * 3);
  const cache = new Map();
  const sel = S.selected;
  for (let i = 0; i < S.n; i++) {
    const c = S.comp[i];
    let rgb = cache.get(c);
    if (!rgb) {
      if (c === NONE) rgb = [45, 45, 45];
      else {
        const cls = S.compClasses.get(c);
        rgb = cls ? classRgb(cls[0]) : compRgb(c);
        if (sel >= 0 && c !== sel) rgb = rgb.map((v) => v * 0.22);
        if (c === sel) rgb = rgb.map((v) => Math.min(255, v * 0.6 + 110));
      }
      cache.set(c, rgb);
    }
    colours[3 * i] = rgb[0]; colours[3 * i + 1] = rgb[1]; colours[3 * i + 2] = rgb[2];
  }
  gl.bindBuffer(gl.ARRAY_BUFFER, buf.col);
  gl.bufferData(gl.ARRAY_BUFFER, colours, gl.DYNAMIC_DRAW);
  // Clicked points in their class colour, the picked point in white, drawn large over the cloud.
  const marks = S.clicks.map((c) => [c.fused, classRgb(c.class)]);
  if (S.pending >= 0) marks.push([S.pending, [255, 255, 255]]);
  const op = new Float32Array(marks.length * 3), oc = new Uint8Array(marks.length * 3);
  marks.forEach(([p, rgb], k) => { for (let d = 0; d < 3; d++) { op[3 * k + d] = S.xyz[3 * p + d]; oc[3 * k + d] = rgb[d]; } });
  gl.bindBuffer(gl.ARRAY_BUFFER, buf.opos); gl.bufferData(gl.ARRAY_BUFFER, op, gl.DYNAMIC_DRAW);
  gl.bindBuffer(gl.ARRAY_BUFFER, buf.ocol); gl.bufferData(gl.ARRAY_BUFFER, oc, gl.DYNAMIC_DRAW);
  overlay.n = marks.length;
  panel();
  redraw();
}

// ---- panel ----
function fmtTime(ms) { const s = Math.floor(ms / 1000); return `${Math.floor(s / 60)} min ${String(s % 60).padStart(2, '0')} s`; }

function panel() {
  const sub = S.sub;
  document.getElementById('where').textContent = `sequence ${S.session.sequence}, sub-sequence ${S.j + 1} of ${S.session.subsequences.length} (scans ${sub.scans[0]}–${sub.scans[sub.scans.length - 1]}), ${S.n.toLocaleString()} points, ${S.nComp} components`;
  document.getElementById('done').textContent = `${S.compClasses.size} / ${S.nComp}`;
  document.getElementById('clicks-here').textContent = S.clicks.length;
  document.getElementById('clicks-all').textContent = S.session.subsequences.reduce((a, p) => a + (p.index === S.j ? S.clicks.length : p.clicks), 0);
  document.getElementById('selected').textContent = S.selected >= 0 ? `${S.selected}${S.selected < S.sub.ground_components ? ' (ground)' : ''}` : 'none';
  const list = document.getElementById('subs');
  list.replaceChildren(...S.session.subsequences.map((p) => {
    const li = document.createElement('li');
    const clicks = p.index === S.j ? S.clicks.length : p.clicks;
    li.innerHTML = `<span>${p.index + 1}. scans ${p.scans[0]}–${p.scans[1] - 1}</span><span>${clicks} clicks</span>`;
    li.className = (p.index === S.j ? 'current ' : '') + (clicks ? 'done' : '');
    li.onclick = () => load(p.index);
    return li;
  }));
}
const showTime = () => { if (S.session) document.getElementById('time').textContent = fmtTime(S.timeBase + performance.now() - S.timeAt); };
setInterval(showTime, 500);

function buildClasses() {
  const box = document.getElementById('classes');
  box.replaceChildren(...S.session.classes.map((c, k) => {
    const b = document.createElement('button');
    b.className = 'cls'; b.id = `class-${c.id}`; b.title = c.name;
    b.innerHTML = `<span class="sw" style="background:rgb(${c.rgb.join(',')})"></span><span>${c.name}</span><kbd>${CLASS_KEYS[k] || ''}</kbd>`;
    b.onclick = () => assign(c.id);
    return b;
  }));
}

// ---- actions ----
function select(c, centre) {
  S.selected = c; S.pending = -1;
  if (centre && c >= 0) cam.target = Array.from(S.centroid.subarray(3 * c, 3 * c + 3));
  recolour();
}

function step(d) {
  if (!S.nComp) return;
  select(((S.selected < 0 ? (d > 0 ? -1 : 0) : S.selected) + d + S.nComp) % S.nComp, true);
}

function skip() { // the next component without a click
  for (let k = 1; k <= S.nComp; k++) {
    const c = (Math.max(S.selected, -1) + k) % S.nComp;
    if (!S.compClasses.has(c)) return select(c, true);
  }
  status('every component has a click', 'saved');
}

function scanOf(p) { // fused index -> (scan, point within its scan)
  const off = S.sub.scan_offsets;
  let k = 0;
  while (off[k + 1] <= p) k++;
  return [S.sub.scans[k], p - off[k]];
}

async function post(path, body) {
  S.saving = true; status('saving…');
  try {
    const r = await api(path, { method: 'POST', headers: { 'content-type': 'application/json' }, body: body ? JSON.stringify(body) : '{}' });
    const saved = await r.json();
    S.clicks = saved.clicks; S.timeBase = saved.time_ms; S.timeAt = performance.now(); showTime();
    S.saving = false; S.error = null;
    return saved;
  } catch (e) {
    S.saving = false; S.error = String(e.message || e);
    status(S.error, 'error');
    return null;
  }
}

async function assign(k) {
  if (S.pending < 0) { status('click a point of that class first', 'error'); return; }
  const [scan, point] = scanOf(S.pending);
  const saved = await post(`api/sub/${S.j}/click`, { scan, point, class: k });
  if (saved) { S.pending = -1; status(`saved: ${S.session.classes[k - 1].name} on scan ${scan}, point ${point}`, 'saved'); recolour(); }
}

async function undo() {
  const saved = await post(`api/sub/${S.j}/undo`);
  if (saved) { status(saved.record ? `undone: ${S.session.classes[saved.record.class - 1].name}` : 'nothing to undo', 'saved'); recolour(); }
}

// The point under the cursor: among the points within 6 px of it, the nearest to the camera.
function pick(px, py) {
  const m = mvp(), w = canvas.clientWidth, h = canvas.clientHeight, r2 = 36;
  let best = -1, bestZ = Infinity;
  const x = S.xyz;
  for (let i = 0; i < S.n; i++) {
    const X = x[3 * i], Y = x[3 * i + 1], Z = x[3 * i + 2];
    const cw = m[3] * X + m[7] * Y + m[11] * Z + m[15];
    if (cw <= 0.1) continue;
    const sx = ((m[0] * X + m[4] * Y + m[8] * Z + m[12]) / cw * 0.5 + 0.5) * w;
    const sy = (0.5 - (m[1] * X + m[5] * Y + m[9] * Z + m[13]) / cw * 0.5) * h;
    const dx = sx - px, dy = sy - py;
    if (dx * dx + dy * dy <= r2 && cw < bestZ) { best = i; bestZ = cw; }
  }
  return best;
}

function clickAt(px, py) {
  const p = pick(px, py);
  if (p < 0) { select(-1); status('no point there'); return; }
  S.selected = S.comp[p] === NONE ? -1 : S.comp[p];
  S.pending = p;
  status(S.comp[p] === NONE ? 'this point is in no component: its click labels the point only' : `point picked in component ${S.comp[p]}: press its class`);
  recolour();
}

// ---- input ----
let drag = null;
canvas.addEventListener('contextmenu', (e) => e.preventDefault());
canvas.addEventListener('mousedown', (e) => { canvas.focus(); drag = { x: e.clientX, y: e.clientY, moved: 0, pan: e.button === 2 || e.shiftKey, button: e.button }; });
window.addEventListener('mousemove', (e) => {
  if (!drag) return;
  const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
  drag.moved += Math.abs(dx) + Math.abs(dy); drag.x = e.clientX; drag.y = e.clientY;
  if (drag.pan) {
    const s = cam.dist * 0.0015, cy = Math.cos(cam.yaw), sy = Math.sin(cam.yaw);
    cam.target[0] += (sy * dx + cy * dy) * s; cam.target[1] += (-cy * dx + sy * dy) * s;
  } else {
    cam.yaw -= dx * 0.006; cam.pitch = Math.max(-1.5, Math.min(1.5, cam.pitch + dy * 0.006));
  }
  redraw();
});
window.addEventListener('mouseup', (e) => {
  if (drag && drag.moved < 4 && drag.button === 0) { const r = canvas.getBoundingClientRect(); clickAt(e.clientX - r.left, e.clientY - r.top); }
  drag = null;
});
canvas.addEventListener('wheel', (e) => { e.preventDefault(); cam.dist = Math.max(1, Math.min(2000, cam.dist * Math.exp(e.deltaY * 0.001))); redraw(); }, { passive: false });
window.addEventListener('resize', redraw);
document.addEventListener('keydown', (e) => {
  if (!S.n || e.ctrlKey || e.metaKey || e.altKey) return;
  const k = CLASS_KEYS.indexOf(e.key);
  if (k >= 0 && k < S.session.classes.length) assign(k + 1);
  else if (e.key === 'n') step(1);
  else if (e.key === 'p') step(-1);
  else if (e.key === 's') skip();
  else if (e.key === 'z') undo();
  else if (e.key === ']' && S.j + 1 < S.session.subsequences.length) load(S.j + 1);
  else if (e.key === '[' && S.j > 0) load(S.j - 1);
  else return;
  e.preventDefault();
});

// ---- loading ----
async function load(j) {
  const t0 = performance.now();
  window.lessReady = false;
  status(`loading sub-sequence ${j + 1}…`);
  try {
    if (S.j >= 0 && S.j !== j) { const p = S.session.subsequences[S.j]; if (p) p.clicks = S.clicks.length; }
    const [meta, raw] = await Promise.all([api(`api/sub/${j}`).then((r) => r.json()), api(`api/sub/${j}/points`).then((r) => r.arrayBuffer())]);
    const head = new Uint32Array(raw, 0, 2);
    S.n = head[0]; S.nComp = head[1];
    S.xyz = new Float32Array(raw, 8, 3 * S.n);
    S.comp = new Uint32Array(raw, 8 + 12 * S.n, S.n);
    S.sub = meta; S.j = j; S.clicks = meta.clicks; S.selected = -1; S.pending = -1;
    // Component centroids, for n/p to bring each into view.
    const sum = new Float64Array(3 * S.nComp), cnt = new Uint32Array(S.nComp);
    let lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    for (let i = 0; i < S.n; i++) {
      for (let d = 0; d < 3; d++) { const v = S.xyz[3 * i + d]; if (v < lo[d]) lo[d] = v; if (v > hi[d]) hi[d] = v; }
      const c = S.comp[i];
      if (c === NONE) continue;
      cnt[c]++; for (let d = 0; d < 3; d++) sum[3 * c + d] += S.xyz[3 * i + d];
    }
    S.centroid = new Float32Array(3 * S.nComp);
    for (let c = 0; c < S.nComp; c++) for (let d = 0; d < 3; d++) S.centroid[3 * c + d] = cnt[c] ? sum[3 * c + d] / cnt[c] : 0;
    cam.target = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]];
    cam.dist = Math.max(20, 0.8 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1]));
    gl.bindBuffer(gl.ARRAY_BUFFER, buf.pos);
    gl.bufferData(gl.ARRAY_BUFFER, S.xyz, gl.STATIC_DRAW);
    recolour();
    draw();
    gl.finish();
    S.loadMs = performance.now() - t0;
    window.lessLoadMs = S.loadMs;
    S.readyAt = performance.now(); // milliseconds since the page's navigation began
    status(`loaded in ${(S.loadMs / 1000).toFixed(2)} s: pick a component (click, or n)`);
    window.lessReady = true;
  } catch (e) {
    S.error = String(e.message || e);
    status(S.error, 'error');
  }
}

async function start() {
  try {
    initGl();
    S.session = await (await api('api/session')).json();
    S.timeBase = S.session.time_ms; S.timeAt = performance.now(); showTime();
    buildClasses();
    if (S.session.warning) console.warn(S.session.warning);
    await load(S.session.resume);
  } catch (e) {
    S.error = String(e.message || e);
    status(S.error, 'error');
  }
}

// What a test (or a curious person) can read and drive without pixels.
window.lessState = () => ({
  j: S.j, points: S.n, components: S.nComp, selected: S.selected, pending: S.pending,
  clicks: S.clicks.length, saving: S.saving, error: S.error, loadMs: S.loadMs, prepareS: S.sub ? S.sub.prepare_s : null, readyAt: S.readyAt,
  subsequences: S.session ? S.session.subsequences.length : 0,
  pendingAt: S.pending >= 0 ? scanOf(S.pending) : null,
});
// Brings fused point i to the middle of the view, from `dist` metres when given (a click at the canvas
// centre then picks it, or a point in front of it; close up, nothing is in front).
window.lessLookAt = (i, dist) => { cam.target = [S.xyz[3 * i], S.xyz[3 * i + 1], S.xyz[3 * i + 2]]; if (dist) cam.dist = dist; draw(); };
window.lessFirstPointOf = (c) => { for (let i = 0; i < S.n; i++) if (S.comp[i] === c) return i; return -1; };

start();
