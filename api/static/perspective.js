// The perspective 3D view of the whole sweep with every box: a pinhole camera orbiting a point
// ahead of the sensor (drag to orbit, wheel to zoom). Plain Canvas 2D, points as pixels with a
// depth buffer (the nearest point of a pixel wins), boxes as wireframes. Loaded before app.js.
"use strict";

const CAMERA_FOV_DEG = 60; // horizontal field of view
const NEAR_M = 0.5; // nothing nearer the camera than this is drawn

function defaultCamera() { // behind and above the sensor, looking ahead and down (LiDAR frame, m, rad)
  return { target: [10, 0, -1], azimuth: 0, elevation: 0.45, distance: 38 };
}

// The camera's frame: eye, forward f, right r, up u (unit vectors) and focal length in pixels.
function perspectiveCamera(canvas, camera) {
  const { target: t, azimuth: a, elevation: e, distance: d } = camera;
  const f = [Math.cos(e) * Math.cos(a), Math.cos(e) * Math.sin(a), -Math.sin(e)];
  const eye = [t[0] - d * f[0], t[1] - d * f[1], t[2] - d * f[2]];
  const r = [Math.sin(a), -Math.cos(a), 0]; // f x z-up, normalised
  const u = [r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2], r[0] * f[1] - r[1] * f[0]];
  const focal = canvas.width / 2 / Math.tan((CAMERA_FOV_DEG * Math.PI) / 360);
  return { eye, f, r, u, focal, w: canvas.width, h: canvas.height };
}

// (x, y, z) -> [px, py, depth] on the canvas, or null behind the near plane.
function projectPerspective(cam, x, y, z) {
  const dx = x - cam.eye[0], dy = y - cam.eye[1], dz = z - cam.eye[2];
  const depth = dx * cam.f[0] + dy * cam.f[1] + dz * cam.f[2];
  if (depth < NEAR_M) return null;
  const right = dx * cam.r[0] + dy * cam.r[1], up = dx * cam.u[0] + dy * cam.u[1] + dz * cam.u[2];
  return [cam.w / 2 + (cam.focal * right) / depth, cam.h / 2 - (cam.focal * up) / depth, depth];
}

function boxCorners(box) { // (8) corners: bottom face then top face
  const c = Math.cos(box.yaw), s = Math.sin(box.yaw), corners = [];
  for (const dz of [-box.h / 2, box.h / 2]) {
    for (const [a, b] of [[1, 1], [1, -1], [-1, -1], [-1, 1]]) {
      const along = (a * box.l) / 2, left = (b * box.w) / 2;
      corners.push([box.x + along * c - left * s, box.y + along * s + left * c, box.z + dz]);
    }
  }
  return corners;
}
const BOX_EDGES = [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]];

// Draws points (N * 3 float32 x y z) coloured by palette[height step] and boxes [{box, colour}].
function drawPerspective(canvas, camera, points, boxes, palette) {
  const cam = perspectiveCamera(canvas, camera), w = canvas.width, h = canvas.height;
  const ctx = canvas.getContext("2d"), image = ctx.createImageData(w, h);
  const pixels = new Uint32Array(image.data.buffer), depths = new Float32Array(w * h).fill(Infinity);
  pixels.fill(0xff000000);
  for (let i = 0; i < points.length; i += 3) {
    const seen = projectPerspective(cam, points[i], points[i + 1], points[i + 2]);
    if (!seen) continue;
    const px = seen[0] | 0, py = seen[1] | 0;
    if (px < 0 || py < 0 || px >= w || py >= h || depths[py * w + px] <= seen[2]) continue;
    depths[py * w + px] = seen[2];
    pixels[py * w + px] = palette[Math.min(255, Math.max(0, ((points[i + 2] + 2.5) * 63.75) | 0))];
  }
  ctx.putImageData(image, 0, 0);
  ctx.lineWidth = 2;
  for (const { box, colour } of boxes) {
    const seen = boxCorners(box).map(([x, y, z]) => projectPerspective(cam, x, y, z));
    ctx.strokeStyle = colour; ctx.beginPath();
    for (const [a, b] of BOX_EDGES) if (seen[a] && seen[b]) { ctx.moveTo(seen[a][0], seen[a][1]); ctx.lineTo(seen[b][0], seen[b][1]); }
    ctx.stroke();
  }
}

// Drag orbits the camera about its target, the wheel moves it nearer or further; redraw() after each.
function attachOrbit(canvas, camera, redraw) {
  let last = null;
  canvas.addEventListener("mousedown", (event) => { last = [event.clientX, event.clientY]; });
  window.addEventListener("mouseup", () => { last = null; });
  canvas.addEventListener("mousemove", (event) => {
    if (!last) return;
    camera.azimuth -= (event.clientX - last[0]) * 0.01;
    camera.elevation = Math.min(1.5, Math.max(0.05, camera.elevation + (event.clientY - last[1]) * 0.01));
    last = [event.clientX, event.clientY]; redraw();
  });
  canvas.addEventListener("wheel", (event) => {
    event.preventDefault();
    camera.distance = Math.min(150, Math.max(5, camera.distance * Math.exp(event.deltaY * 0.001))); redraw();
  }, { passive: false });
}
