// flower-seg annotate: the page. Paint flower / background traces on a display copy of the
// photograph, grow them into a mask on the server (Refine = RGR seeded by the traces), toggle
// blobs, save. Three canvas layers (photo, mask, traces) at the display resolution sit in one
// element that is zoomed and panned with a CSS transform, so the browser composites them on the
// GPU and a 5184x3456 photograph stays smooth. Strokes are kept as vectors (undo replays them)
// and as a draft in localStorage, so a closed tab loses no stroke.
'use strict';

const COLOURS = {flower: '#ff00ff', background: '#00e5ff'};  // as TRACE_COLOURS on the server
const MASK_RGB = [255, 214, 0];
const $ = (id) => document.getElementById(id);

const state = {
  folder: '', images: [], stem: null, info: null, version: null,
  tool: 'flower', size: 12, zoom: 1, tx: 0, ty: 0,
  strokes: [], savedStrokes: 0, history: [], future: [], baseTraces: null,
  mask: null, maskToken: 0, busy: 0, loadToken: 0,
  showMask: true, showTraces: true, space: false, drag: null,
};

const photoLayer = $('photo-layer');
const maskLayer = $('mask-layer');
const traceLayer = $('trace-layer');
const traceCtx = traceLayer.getContext('2d', {willReadFrequently: true});
const viewport = $('viewport');
const stage = $('stage');

// -- messages and busy state ----------------------------------------------------------------

function say(text, kind = '') {
  const box = $('message');
  box.textContent = text;
  box.className = kind;
}

function busy(delta) {
  state.busy += delta;
  document.body.dataset.busy = String(state.busy);
  for (const id of ['refine', 'save', 'save-traces']) $(id).disabled = state.busy > 0 || !state.info;
}

async function api(path, body) {
  const options = body === undefined ? {} : {
    method: 'POST', headers: {'Content-Type': 'application/json'}, body: JSON.stringify(body)};
  const response = await fetch(path, options);
  let payload = null;
  const type = response.headers.get('Content-Type') || '';
  if (type.startsWith('application/json')) payload = await response.json();
  if (!response.ok) {
    const error = new Error(payload && payload.error ? payload.error : `${response.status}`);
    error.status = response.status;
    throw error;
  }
  return payload === null ? response : payload;
}

// -- encoding -------------------------------------------------------------------------------

function blobToBase64(blob) {
  return new Promise((resolve, reject) => {
    const reader = new FileReader();
    reader.onload = () => resolve(reader.result.slice(reader.result.indexOf(',') + 1));
    reader.onerror = () => reject(reader.error);
    reader.readAsDataURL(blob);
  });
}

async function base64ToBlob(text, type) {
  return (await fetch(`data:${type};base64,${text}`)).blob();
}

async function gzip(bytes) {
  const stream = new Blob([bytes]).stream().pipeThrough(new CompressionStream('gzip'));
  return new Blob([await new Response(stream).arrayBuffer()]);
}

// Trace labels at display size: 0 none, 1 background, 2 flower (by the stroke colours).
function traceLabels() {
  const {width, height} = traceLayer;
  const data = traceCtx.getImageData(0, 0, width, height).data;
  const labels = new Uint8Array(width * height);
  for (let i = 0, p = 0; p < labels.length; i += 4, p++) {
    if (data[i + 3] >= 128) labels[p] = data[i] >= data[i + 1] ? 2 : 1;
  }
  return labels;
}

async function tracesPayload() {
  return blobToBase64(await gzip(traceLabels()));
}

// -- view: zoom and pan ---------------------------------------------------------------------

function applyView() {
  stage.style.transform = `translate(${state.tx}px, ${state.ty}px) scale(${state.zoom})`;
  const pixelated = state.zoom >= 2 ? 'pixelated' : 'auto';
  for (const layer of [photoLayer, maskLayer, traceLayer]) layer.style.imageRendering = pixelated;
  const info = state.info;
  const photoZoom = info ? state.zoom * info.display_width / info.width : state.zoom;
  $('zoom-value').textContent = `${Math.round(photoZoom * 100)} % of the photo`;
  updateCursor();
}

function fit() {
  if (!state.info) return;
  const {clientWidth: vw, clientHeight: vh} = viewport;
  const {display_width: dw, display_height: dh} = state.info;
  state.zoom = Math.min(vw / dw, vh / dh) * 0.98;
  state.tx = (vw - dw * state.zoom) / 2;
  state.ty = (vh - dh * state.zoom) / 2;
  applyView();
}

function zoomAt(factor, cx, cy) {
  const zoom = Math.min(32, Math.max(0.02, state.zoom * factor));
  const f = zoom / state.zoom;
  state.tx = cx - (cx - state.tx) * f;
  state.ty = cy - (cy - state.ty) * f;
  state.zoom = zoom;
  applyView();
}

// Viewport-relative pointer position -> display pixel.
function toDisplay(event) {
  const rect = viewport.getBoundingClientRect();
  return [(event.clientX - rect.left - state.tx) / state.zoom,
    (event.clientY - rect.top - state.ty) / state.zoom];
}

let lastPointer = null;

function updateCursor(event) {
  if (event) lastPointer = [event.clientX, event.clientY];
  const cursor = $('cursor');
  const painting = ['flower', 'background', 'eraser'].includes(state.tool);
  if (!lastPointer || !painting || state.space) {
    cursor.style.display = 'none';
    return;
  }
  const rect = viewport.getBoundingClientRect();
  const d = state.size * state.zoom;
  cursor.style.display = 'block';
  cursor.style.width = cursor.style.height = `${d}px`;
  cursor.style.left = `${lastPointer[0] - rect.left - d / 2}px`;
  cursor.style.top = `${lastPointer[1] - rect.top - d / 2}px`;
}

// -- traces ---------------------------------------------------------------------------------

function strokeStyle(ctx, stroke) {
  ctx.globalCompositeOperation = stroke.tool === 'eraser' ? 'destination-out' : 'source-over';
  ctx.strokeStyle = ctx.fillStyle = COLOURS[stroke.tool] || '#000';
  ctx.lineWidth = stroke.size;
  ctx.lineCap = 'round';
  ctx.lineJoin = 'round';
}

function drawSegment(stroke, from, to) {
  strokeStyle(traceCtx, stroke);
  traceCtx.beginPath();
  if (from[0] === to[0] && from[1] === to[1]) {
    traceCtx.arc(to[0], to[1], stroke.size / 2, 0, 2 * Math.PI);
    traceCtx.fill();
  } else {
    traceCtx.moveTo(from[0], from[1]);
    traceCtx.lineTo(to[0], to[1]);
    traceCtx.stroke();
  }
}

function drawStroke(stroke) {
  const points = stroke.points;
  drawSegment(stroke, points[0], points[0]);
  if (points.length < 2) return;
  strokeStyle(traceCtx, stroke);
  traceCtx.beginPath();
  traceCtx.moveTo(points[0][0], points[0][1]);
  for (const [x, y] of points.slice(1)) traceCtx.lineTo(x, y);
  traceCtx.stroke();
}

function redrawTraces() {
  traceCtx.globalCompositeOperation = 'source-over';
  traceCtx.clearRect(0, 0, traceLayer.width, traceLayer.height);
  if (state.baseTraces) traceCtx.drawImage(state.baseTraces, 0, 0);
  for (const stroke of state.strokes) drawStroke(stroke);
}

function draftKey(stem) {
  return `flower-seg-annotate:${state.folder}:${stem}`;
}

function saveDraft() {
  if (!state.stem) return;
  try {
    if (state.strokes.length) {
      // ``saved``: how many of the strokes the saved traces of ``version`` already hold.
      localStorage.setItem(draftKey(state.stem), JSON.stringify(
        {version: state.version, saved: state.savedStrokes, strokes: state.strokes}));
    } else {
      localStorage.removeItem(draftKey(state.stem));
    }
  } catch (error) {
    say(`Could not keep a draft of the strokes in the browser: ${error.message}`, 'error');
  }
}

// -- mask -----------------------------------------------------------------------------------

async function setMask(blob) {
  state.mask = blob;
  const token = ++state.maskToken;
  const ctx = maskLayer.getContext('2d');
  const {width, height} = maskLayer;
  if (!blob) {
    ctx.clearRect(0, 0, width, height);
    return;
  }
  const bitmap = await createImageBitmap(blob, {
    resizeWidth: width, resizeHeight: height, resizeQuality: 'medium'});
  if (token !== state.maskToken) return;
  const scratch = new OffscreenCanvas(width, height).getContext('2d');
  scratch.drawImage(bitmap, 0, 0);
  const image = scratch.getImageData(0, 0, width, height);
  const data = image.data;
  for (let i = 0; i < data.length; i += 4) {
    const on = data[i] >= 128;
    data[i] = MASK_RGB[0];
    data[i + 1] = MASK_RGB[1];
    data[i + 2] = MASK_RGB[2];
    data[i + 3] = on ? 255 : 0;
  }
  ctx.putImageData(image, 0, 0);
}

// -- history --------------------------------------------------------------------------------

function record(action) {
  state.history.push(action);
  state.future = [];
  updateUndo();
}

function updateUndo() {
  $('undo').disabled = !state.history.length;
  $('redo').disabled = !state.future.length;
}

function undo() {
  const action = state.history.pop();
  if (!action) return;
  state.future.push(action);
  if (action.kind === 'stroke') {
    state.strokes.pop();
    redrawTraces();
    saveDraft();
  } else {
    setMask(action.before);
  }
  updateUndo();
}

function redo() {
  const action = state.future.pop();
  if (!action) return;
  state.history.push(action);
  if (action.kind === 'stroke') {
    state.strokes.push(action.stroke);
    drawStroke(action.stroke);
    saveDraft();
  } else {
    setMask(action.after);
  }
  updateUndo();
}

// -- the image list -------------------------------------------------------------------------

async function loadList() {
  const payload = await api('/api/images');
  state.folder = payload.folder;
  state.images = payload.images;
  $('folder').textContent = payload.folder;
  renderList();
}

function renderList() {
  const list = $('image-list');
  list.replaceChildren();
  for (const image of state.images) {
    const item = document.createElement('li');
    item.dataset.stem = image.stem;
    item.dataset.status = image.status;
    if (image.message) item.classList.add('warn');
    if (image.stem === state.stem) item.classList.add('current');
    item.title = image.message || image.file;
    const name = document.createElement('span');
    name.className = 'name';
    name.textContent = image.file;
    const badge = document.createElement('span');
    badge.className = 'badge';
    badge.textContent = image.status;
    item.append(name, badge);
    item.addEventListener('click', () => openImage(image.stem));
    list.append(item);
  }
  const count = (status) => state.images.filter((i) => i.status === status).length;
  $('progress').textContent = `${count('labelled')} of ${state.images.length} labelled, ` +
    `${count('partly labelled')} partly, ${count('unreadable')} unreadable`;
}

function setStatus(stem, status, message) {
  const image = state.images.find((i) => i.stem === stem);
  if (image) {
    image.status = status;
    image.message = message;
  }
  renderList();
}

function startStem() {
  const stems = state.images.map((i) => i.stem);
  const hash = decodeURIComponent(location.hash.slice(1));
  if (stems.includes(hash)) return hash;
  const last = localStorage.getItem(`flower-seg-annotate:${state.folder}:last`);
  const lastImage = state.images.find((i) => i.stem === last);
  if (lastImage && lastImage.status !== 'labelled') return last;
  const todo = state.images.find((i) => i.status === 'unlabelled' || i.status === 'partly labelled');
  return (todo || state.images[0] || {}).stem;
}

function step(delta) {
  const index = state.images.findIndex((i) => i.stem === state.stem);
  const next = state.images[index + delta];
  if (next) openImage(next.stem);
}

// -- opening a photograph -------------------------------------------------------------------

async function openImage(stem) {
  const token = ++state.loadToken;
  busy(+1);
  document.body.dataset.loaded = '';
  state.stem = stem;
  state.info = null;
  state.strokes = [];
  state.savedStrokes = 0;
  state.history = [];
  state.future = [];
  state.baseTraces = null;
  state.mask = null;
  updateUndo();
  renderList();
  history.replaceState(null, '', `#${encodeURIComponent(stem)}`);
  localStorage.setItem(`flower-seg-annotate:${state.folder}:last`, stem);
  try {
    say(`Opening ${stem}...`, 'busy');
    const info = await api(`/api/images/${encodeURIComponent(stem)}`);
    if (token !== state.loadToken) return;
    state.version = info.version;
    for (const layer of [photoLayer, maskLayer, traceLayer]) {
      layer.width = info.display_width;
      layer.height = info.display_height;
    }
    state.info = info;
    fit();
    const photo = new Image();
    photo.src = `/api/images/${encodeURIComponent(stem)}/photo.jpg?v=${Date.now()}`;
    await photo.decode();
    if (token !== state.loadToken) return;
    photoLayer.getContext('2d').drawImage(photo, 0, 0, info.display_width, info.display_height);
    if (info.has_traces) {
      const response = await api(`/api/images/${encodeURIComponent(stem)}/traces.png`);
      state.baseTraces = await createImageBitmap(await response.blob());
    }
    const draft = JSON.parse(localStorage.getItem(draftKey(stem)) || 'null');
    let restored = '';
    if (draft && draft.version === info.version && draft.strokes.length) {
      // Replaying strokes that the saved traces already hold paints the same pixels again.
      state.strokes = draft.strokes;
      state.savedStrokes = Math.min(draft.saved || 0, draft.strokes.length);
      state.history = draft.strokes.map((stroke) => ({kind: 'stroke', stroke}));
      const unsaved = draft.strokes.length - state.savedStrokes;
      if (unsaved > 0) restored = ` Restored ${unsaved} unsaved stroke(s) from this browser.`;
    }
    redrawTraces();
    updateUndo();
    const warning = info.message ? ` Warning: ${info.message}; it is not used, and Save ` +
      'keeps it as .bak.' : '';
    if (info.has_mask) {
      const response = await api(`/api/images/${encodeURIComponent(stem)}/mask.png`);
      await setMask(await response.blob());
      say(`${info.file}: the saved mask (${info.status}).${restored}${warning}`,
        warning ? 'error' : 'ok');
    } else {
      say(`${info.file}: scoring with the model for the starting mask...`, 'busy');
      const result = await api(`/api/images/${encodeURIComponent(stem)}/refine`,
        {traces: await tracesPayload()});
      if (token !== state.loadToken) return;
      await setMask(await base64ToBlob(result.mask, 'image/png'));
      say(`${info.file}: the model's mask (scored in ${result.score_seconds} s, RGR ` +
        `${result.seconds} s). Paint traces and press Refine.${restored}${warning}`,
      warning ? 'error' : 'ok');
    }
    document.body.dataset.loaded = stem;
  } catch (error) {
    if (token !== state.loadToken) return;
    state.info = null;
    for (const layer of [photoLayer, maskLayer, traceLayer]) {
      layer.getContext('2d').clearRect(0, 0, layer.width, layer.height);
    }
    if (error.status === 422) setStatus(stem, 'unreadable', error.message);
    say(error.message, 'error');
    document.body.dataset.loaded = `error:${stem}`;
  } finally {
    busy(-1);
  }
}

// -- actions --------------------------------------------------------------------------------

async function refine() {
  if (!state.info || state.busy) return;
  const stem = state.stem;
  busy(+1);
  say('Refining: RGR grows the traces...', 'busy');
  try {
    const result = await api(`/api/images/${encodeURIComponent(stem)}/refine`,
      {traces: await tracesPayload()});
    if (stem !== state.stem) return;
    const blob = await base64ToBlob(result.mask, 'image/png');
    record({kind: 'mask', before: state.mask, after: blob});
    await setMask(blob);
    say(`Refined in ${result.seconds} s (RGR at x${result.work_scale}); ` +
      `${(result.flower_fraction * 100).toFixed(2)} % flower.`, 'ok');
  } catch (error) {
    say(`Refine failed: ${error.message}`, 'error');
  } finally {
    busy(-1);
  }
}

async function toggleAt(point) {
  if (!state.info || !state.mask || state.busy) return;
  const info = state.info;
  const x = Math.floor(point[0] * info.width / info.display_width);
  const y = Math.floor(point[1] * info.height / info.display_height);
  if (x < 0 || y < 0 || x >= info.width || y >= info.height) return;
  const stem = state.stem;
  busy(+1);
  try {
    const result = await api(`/api/images/${encodeURIComponent(stem)}/toggle`,
      {mask: await blobToBase64(state.mask), x, y});
    if (stem !== state.stem) return;
    const blob = await base64ToBlob(result.mask, 'image/png');
    record({kind: 'mask', before: state.mask, after: blob});
    await setMask(blob);
    say(`${result.turned_on ? 'Added' : 'Removed'} a blob of ${result.changed} pixels.`, 'ok');
  } catch (error) {
    say(error.message, 'error');
  } finally {
    busy(-1);
  }
}

async function save(tracesOnly) {
  if (!state.info || state.busy) return;
  if (!tracesOnly && !state.mask) {
    say('No mask to save yet: press Refine first.', 'error');
    return;
  }
  const stem = state.stem;
  busy(+1);
  say('Saving...', 'busy');
  try {
    const result = await api(`/api/images/${encodeURIComponent(stem)}/save`, {
      mask: tracesOnly ? null : await blobToBase64(state.mask),
      traces: await tracesPayload(), version: state.version});
    localStorage.removeItem(draftKey(stem));
    if (stem === state.stem) {
      state.version = result.version;
      state.savedStrokes = state.strokes.length;
      saveDraft();
    }
    setStatus(stem, result.status, result.message);
    const kept = result.set_aside.length ?
      ` The old unusable file(s) were kept as ${result.set_aside.join(', ')}.` : '';
    say(`Saved ${tracesOnly ? 'the traces' : 'the mask and traces'} of ${stem} ` +
      `(${result.status}).${kept} Press N for the next photo.`, 'ok');
  } catch (error) {
    say(`Not saved: ${error.message}`, 'error');
  } finally {
    busy(-1);
  }
}

function setTool(tool) {
  state.tool = tool;
  for (const button of document.querySelectorAll('[data-tool]')) {
    button.classList.toggle('active', button.dataset.tool === tool);
  }
  viewport.style.cursor = tool === 'toggle' ? 'pointer' : '';
  updateCursor();
}

function setSize(size) {
  state.size = Math.max(1, Math.min(120, Math.round(size)));
  $('brush-size').value = state.size;
  $('brush-size-value').textContent = state.size;
  updateCursor();
}

// -- pointer input --------------------------------------------------------------------------

viewport.addEventListener('contextmenu', (event) => event.preventDefault());

viewport.addEventListener('pointerdown', (event) => {
  if (!state.info) return;
  viewport.setPointerCapture(event.pointerId);
  const panning = event.button === 1 || event.button === 2 || (event.button === 0 && state.space);
  if (panning) {
    state.drag = {kind: 'pan', x: event.clientX, y: event.clientY};
    viewport.classList.add('panning');
    return;
  }
  if (event.button !== 0) return;
  const point = toDisplay(event);
  if (state.tool === 'toggle') {
    toggleAt(point);
    return;
  }
  const stroke = {tool: state.tool, size: state.size, points: [point]};
  state.drag = {kind: 'stroke', stroke};
  drawSegment(stroke, point, point);
});

viewport.addEventListener('pointermove', (event) => {
  updateCursor(event);
  const drag = state.drag;
  if (!drag) return;
  if (drag.kind === 'pan') {
    state.tx += event.clientX - drag.x;
    state.ty += event.clientY - drag.y;
    drag.x = event.clientX;
    drag.y = event.clientY;
    applyView();
    return;
  }
  const events = event.getCoalescedEvents ? event.getCoalescedEvents() : [];
  for (const e of events.length ? events : [event]) {
    const point = toDisplay(e).map((v) => Math.round(v * 10) / 10);
    const points = drag.stroke.points;
    drawSegment(drag.stroke, points[points.length - 1], point);
    points.push(point);
  }
});

function endDrag() {
  const drag = state.drag;
  state.drag = null;
  viewport.classList.remove('panning');
  if (drag && drag.kind === 'stroke') {
    state.strokes.push(drag.stroke);
    record({kind: 'stroke', stroke: drag.stroke});
    saveDraft();
  }
}

viewport.addEventListener('pointerup', endDrag);
viewport.addEventListener('pointercancel', endDrag);
viewport.addEventListener('pointerleave', () => {
  lastPointer = null;
  updateCursor();
});

viewport.addEventListener('wheel', (event) => {
  event.preventDefault();
  const rect = viewport.getBoundingClientRect();
  zoomAt(Math.exp(-event.deltaY * 0.0015), event.clientX - rect.left, event.clientY - rect.top);
}, {passive: false});

window.addEventListener('resize', fit);

// -- keyboard -------------------------------------------------------------------------------

const KEYS = {
  f: () => setTool('flower'), b: () => setTool('background'), e: () => setTool('eraser'),
  t: () => setTool('toggle'), '[': () => setSize(state.size / 1.25), ']': () => setSize(state.size * 1.25 + 1),
  r: refine, s: () => save(false), S: () => save(true), n: () => step(1), p: () => step(-1),
  0: fit, '+': () => zoomAt(1.25, viewport.clientWidth / 2, viewport.clientHeight / 2),
  '=': () => zoomAt(1.25, viewport.clientWidth / 2, viewport.clientHeight / 2),
  '-': () => zoomAt(0.8, viewport.clientWidth / 2, viewport.clientHeight / 2),
  m: () => toggleLayer('show-mask'), h: () => toggleLayer('show-traces'),
  '?': () => { $('help').open = !$('help').open; },
};

function toggleLayer(id) {
  $(id).checked = !$(id).checked;
  $(id).dispatchEvent(new Event('change'));
}

window.addEventListener('keydown', (event) => {
  if (event.target.tagName === 'INPUT' && event.target.type !== 'range' &&
      event.target.type !== 'checkbox') return;
  if (event.key === ' ') {
    state.space = true;
    viewport.classList.add('panning');
    updateCursor();
    event.preventDefault();
    return;
  }
  const ctrl = event.ctrlKey || event.metaKey;
  const key = event.key.length === 1 ? event.key.toLowerCase() : event.key;
  if (ctrl && key === 'z') {
    (event.shiftKey ? redo : undo)();
  } else if (ctrl && key === 'y') {
    redo();
  } else if (!ctrl && !event.altKey) {
    const action = KEYS[event.shiftKey && key === 's' ? 'S' : (KEYS[event.key] ? event.key : key)];
    if (!action) return;
    action();
  } else {
    return;
  }
  event.preventDefault();
});

window.addEventListener('keyup', (event) => {
  if (event.key === ' ') {
    state.space = false;
    viewport.classList.remove('panning');
    updateCursor();
  }
});

// -- buttons --------------------------------------------------------------------------------

for (const button of document.querySelectorAll('[data-tool]')) {
  button.addEventListener('click', () => setTool(button.dataset.tool));
}
$('brush-size').addEventListener('input', (event) => setSize(Number(event.target.value)));
$('undo').addEventListener('click', undo);
$('redo').addEventListener('click', redo);
$('refine').addEventListener('click', refine);
$('save').addEventListener('click', () => save(false));
$('save-traces').addEventListener('click', () => save(true));
$('show-mask').addEventListener('change', (event) => {
  maskLayer.style.visibility = event.target.checked ? 'visible' : 'hidden';
});
$('show-traces').addEventListener('change', (event) => {
  traceLayer.style.visibility = event.target.checked ? 'visible' : 'hidden';
});

// For the browser tests and the curious: the page's state and a display-pixel -> screen mapping.
window.annotator = {
  state, traceLabels, fit, zoomAt,
  displayToClient(x, y) {
    const rect = viewport.getBoundingClientRect();
    return [rect.left + state.tx + x * state.zoom, rect.top + state.ty + y * state.zoom];
  },
};

(async () => {
  setTool('flower');
  setSize(12);
  busy(0);
  try {
    await loadList();
    const stem = startStem();
    if (stem) await openImage(stem);
  } catch (error) {
    say(`Cannot reach the annotation server: ${error.message}`, 'error');
  }
})();
