// Geometry of the scan UI (viewer, editor and review mode): radar-frame
// metres <-> image pixels, rotated boxes, the velocity prediction of a box
// into the next scan, and the client-side tone mapping of the radar image.
// Pure functions, no DOM.

// The Cartesian image the UI asks for: the server's default geometry
// (pyboreas' visualisation, 640 px at 0.2384 m/px). The API does not
// describe it in a scan's metadata (a scan's own resolution_m is its polar
// bin size), so it is written here once and sent with every image request.
export const IMAGE = Object.freeze({ resolution_m: 0.2384, width_px: 640 });

// Cartesian image geometry (pyboreas, as the server renders cartesian.png):
// x forward is up the image, y right; the centre of pixel (row i, col j) is
// at x = c - i*res, y = -c + j*res with c = (W/2 - 0.5)*res for even W and
// floor(W/2)*res for odd W. "Image units" below put pixel j's centre at
// j + 0.5 (pixel j spans [j, j+1]), which is how SVG and canvas draw it.
export function centreOffset(res, width) {
  return width % 2 === 0 ? (width / 2 - 0.5) * res : Math.floor(width / 2) * res;
}

export function metricToImage(x, y, res, width) {
  const c = centreOffset(res, width);
  return [(y + c) / res + 0.5, (c - x) / res + 0.5];
}

export function imageToMetric(u, v, res, width) {
  const c = centreOffset(res, width);
  return [c - (v - 0.5) * res, (u - 0.5) * res - c];
}

// Corners of a box (x, y centre, yaw from +x toward +y, length l along the
// heading, width w), in the radar frame: front-left, front-right,
// rear-right, rear-left (the width axis is (-sin, cos)).
export function boxCorners(b) {
  const c = Math.cos(b.yaw), s = Math.sin(b.yaw);
  const hl = b.l / 2, hw = b.w / 2;
  return [[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]].map(([a, d]) => [b.x + a * c - d * s, b.y + a * s + d * c]);
}

// The middle of the box's front edge (the end of its heading line).
export function boxFront(b) {
  return [b.x + (b.l / 2) * Math.cos(b.yaw), b.y + (b.l / 2) * Math.sin(b.yaw)];
}

// Whether radar-frame point (x, y) is inside the box.
export function insideBox(b, x, y) {
  const c = Math.cos(b.yaw), s = Math.sin(b.yaw);
  const dx = x - b.x, dy = y - b.y;
  const a = dx * c + dy * s, d = -dx * s + dy * c;
  return Math.abs(a) <= b.l / 2 && Math.abs(d) <= b.w / 2;
}

// The box drawn by dragging from p0 to p1 along the vehicle (length and
// heading) and then moving to p2 (the width is twice p2's distance from the
// p0-p1 line). Heading points from p0 to p1.
export function boxFromDrag(p0, p1, p2) {
  const dx = p1[0] - p0[0], dy = p1[1] - p0[1];
  const l = Math.hypot(dx, dy);
  const yaw = Math.atan2(dy, dx);
  let w = 0;
  if (p2 && l > 0) {
    const ex = p2[0] - p0[0], ey = p2[1] - p0[1];
    w = 2 * Math.abs(-ex * Math.sin(yaw) + ey * Math.cos(yaw));
  }
  return { x: (p0[0] + p1[0]) / 2, y: (p0[1] + p1[1]) / 2, yaw, l, w };
}

export function wrapAngle(a) {
  return Math.atan2(Math.sin(a), Math.cos(a));
}

// The box's velocity over ground in the radar frame's axes, m/s: its own
// vx, vy when given, else the Doppler v_long along its heading, else null.
export function boxVelocity(b) {
  if (b.vx != null && b.vy != null) return [b.vx, b.vy];
  if (b.doppler && b.doppler.v_long != null) return [b.doppler.v_long * Math.cos(b.yaw), b.doppler.v_long * Math.sin(b.yaw)];
  return null;
}

// The box predicted into the next scan, dt_s later: constant velocity over
// ground, and, when the scan's ego velocity (vx, vy, m/s, radar frame) is
// known, the radar's own displacement removed (ego rotation over one scan
// interval is neglected). Without a velocity the box is copied in place.
export function predictBox(b, dt_s, ego) {
  const v = boxVelocity(b) || [0, 0];
  const e = ego && ego.vx != null && ego.vy != null ? [ego.vx, ego.vy] : [0, 0];
  return { ...b, x: b.x + (v[0] - e[0]) * dt_s, y: b.y + (v[1] - e[1]) * dt_s };
}

// Colour maps: anchors (value in [0, 1], r, g, b) interpolated linearly.
export const COLOUR_MAPS = {
  grey: [[0, 0, 0, 0], [1, 255, 255, 255]],
  viridis: [[0, 68, 1, 84], [0.25, 59, 82, 139], [0.5, 33, 145, 140], [0.75, 94, 201, 98], [1, 253, 231, 37]],
  hot: [[0, 0, 0, 0], [0.4, 230, 0, 0], [0.8, 255, 210, 0], [1, 255, 255, 255]],
};

// A 256-entry RGB lookup: v -> colour(clamp(gain * v / 255) ^ gamma).
export function toneLut(gain, gamma, map) {
  const anchors = COLOUR_MAPS[map] || COLOUR_MAPS.grey;
  const lut = new Uint8ClampedArray(256 * 3);
  for (let v = 0; v < 256; v++) {
    const t = Math.pow(Math.min(1, (gain * v) / 255), gamma);
    let k = 1;
    while (k < anchors.length - 1 && anchors[k][0] < t) k++;
    const [t0, r0, g0, b0] = anchors[k - 1], [t1, r1, g1, b1] = anchors[k];
    const f = t1 > t0 ? Math.min(1, Math.max(0, (t - t0) / (t1 - t0))) : 0;
    lut[3 * v] = r0 + f * (r1 - r0);
    lut[3 * v + 1] = g0 + f * (g1 - g0);
    lut[3 * v + 2] = b0 + f * (b1 - b0);
  }
  return lut;
}

// A "nice" scale-bar length (1, 2 or 5 times a power of ten) near target_m.
export function niceLength(target_m) {
  const p = Math.pow(10, Math.floor(Math.log10(target_m)));
  for (const m of [1, 2, 5, 10]) if (m * p >= target_m) return m * p;
  return 10 * p;
}
