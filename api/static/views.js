// The review page's orthographic views: the whole sweep from above, and the top, side and rear
// views around the selected box (as in SUSTechPOINTS). Plain Canvas 2D; loaded before app.js,
// whose `page` (the points, the boxes) it draws.
"use strict";

const OVERVIEW_M = 40; // the whole-sweep view spans +-40 m around the sensor

function heightColour(z) { // blue (low) -> cyan -> green -> yellow -> orange (high), -2.5..1.5 m
  const stops = [[0, 80, 255], [0, 220, 200], [60, 220, 60], [250, 220, 0], [255, 120, 0]];
  const t = Math.min(0.9999, Math.max(0, (z + 2.5) / 4)) * (stops.length - 1);
  const i = Math.floor(t), f = t - i, a = stops[i], b = stops[i + 1];
  return [0, 1, 2].map((k) => Math.round(a[k] + (b[k] - a[k]) * f));
}
const PALETTE = new Uint32Array(256); // little-endian RGBA words, one per height step
for (let i = 0; i < 256; i++) { const [r, g, b] = heightColour(-2.5 + (4 * i) / 255); PALETTE[i] = (255 << 24) | (b << 16) | (g << 8) | r; }

// A view maps a point (x, y, z) to pixels: project(x, y, z) -> [u, v] in metres on screen axes.
function overviewView(canvas) {
  const scale = canvas.width / (2 * OVERVIEW_M);
  return { canvas, scale, cu: 0, cv: 0, project: (x, y) => [-y, x] };
}
function boxView(canvas, box, kind) {
  const span = Math.max(box.l, box.w, box.h) * 0.75 + 1.5;
  const c = Math.cos(box.yaw), s = Math.sin(box.yaw);
  const local = (x, y) => [(x - box.x) * c + (y - box.y) * s, -(x - box.x) * s + (y - box.y) * c];
  const projections = {
    bev: (x, y) => { const [u, v] = local(x, y); return [-v, u]; }, // heading up
    side: (x, y, z) => { const [u, v] = local(x, y); return Math.abs(v) > box.w / 2 + 0.6 ? null : [u, z - box.z]; },
    rear: (x, y, z) => { const [u, v] = local(x, y); return Math.abs(u) > box.l / 2 + 0.6 ? null : [-v, z - box.z]; },
  };
  return { canvas, scale: canvas.width / (2 * span), cu: 0, cv: 0, project: projections[kind], local, box, kind };
}

function toPixel(view, u, v) { return [view.canvas.width / 2 + (u - view.cu) * view.scale, view.canvas.height / 2 - (v - view.cv) * view.scale]; }

function drawPoints(view) {
  const { canvas } = view, w = canvas.width, h = canvas.height, ctx = canvas.getContext("2d");
  const image = ctx.createImageData(w, h), pixels = new Uint32Array(image.data.buffer);
  pixels.fill(0xff000000);
  const p = page.points, half = w / 2, s = view.scale;
  for (let i = 0; i < p.length; i += 3) {
    const uv = view.project(p[i], p[i + 1], p[i + 2]);
    if (!uv) continue;
    const px = (half + uv[0] * s) | 0, py = (h / 2 - uv[1] * s) | 0;
    if (px < 0 || py < 0 || px >= w || py >= h) continue;
    const level = Math.min(255, Math.max(0, ((p[i + 2] + 2.5) * 63.75) | 0));
    pixels[py * w + px] = PALETTE[level];
  }
  ctx.putImageData(image, 0, 0);
}

function boxOutline(view, box) { // the box's bird's-eye rectangle or side / rear face, in screen metres
  const c = Math.cos(box.yaw), s = Math.sin(box.yaw), corners = [];
  if (view.kind === "side") return [[-box.l / 2, -box.h / 2], [box.l / 2, -box.h / 2], [box.l / 2, box.h / 2], [-box.l / 2, box.h / 2]].map(([u, z]) => [u, z + box.z - view.box.z]);
  if (view.kind === "rear") return [[-box.w / 2, -box.h / 2], [box.w / 2, -box.h / 2], [box.w / 2, box.h / 2], [-box.w / 2, box.h / 2]].map(([v, z]) => [-v, z + box.z - view.box.z]);
  for (const [a, b] of [[1, 1], [1, -1], [-1, -1], [-1, 1]]) {
    const x = box.x + (a * box.l / 2) * c - (b * box.w / 2) * s, y = box.y + (a * box.l / 2) * s + (b * box.w / 2) * c;
    corners.push(view.project(x, y, box.z));
  }
  return corners;
}

function strokeBox(view, box, colour) {
  const ctx = view.canvas.getContext("2d"), outline = boxOutline(view, box);
  ctx.strokeStyle = colour; ctx.lineWidth = 2; ctx.beginPath();
  outline.forEach(([u, v], i) => { const [px, py] = toPixel(view, u, v); if (i) ctx.lineTo(px, py); else ctx.moveTo(px, py); });
  ctx.closePath(); ctx.stroke();
  if (!view.kind || view.kind === "bev") { // heading tick
    const nose = view.project(box.x + Math.cos(box.yaw) * box.l / 2, box.y + Math.sin(box.yaw) * box.l / 2, box.z);
    const [cx, cy] = toPixel(view, ...view.project(box.x, box.y, box.z)), [nx, ny] = toPixel(view, ...nose);
    ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(nx, ny); ctx.stroke();
  }
}

