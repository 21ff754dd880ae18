// A field of consciousness through an agent's projective chart, as the human page and the view draw it.
// facts: {chart_extent: [right', up'], floor: [{label, pts: [[r, u], [r, u]]}]} (services/ui/chart.py);
// view: [{name, tris: [[[r, u, z] x3], ...]}]; colourOf(name) -> "#rrggbb"; zoom: 1 = the whole chart.
// Returns {faces: number of faces drawn, colours: {name: colour}}.
function drawField(c, facts, view, colourOf, zoom) {
  const g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const [ex, ey] = facts.chart_extent, s = zoom * c.width / (2 * ex), hy = 0.4 * c.height;  // horizon at 40 % height
  const X = (r) => c.width / 2 + r * s, Y = (u) => hy - u * s;
  // sky above the horizon (up' = 0 at infinity), floor below it
  g.fillStyle = "#eef4fb"; g.fillRect(X(-ex), Y(ey), 2 * ex * s, ey * s);
  g.fillStyle = "#efe9df"; g.fillRect(X(-ex), Y(0), 2 * ex * s, ey * s);
  g.strokeStyle = "#9a8f7a"; g.lineWidth = 1; g.beginPath(); g.moveTo(X(-ex), Y(0)); g.lineTo(X(ex), Y(0)); g.stroke();
  g.fillStyle = "#6b6352"; g.font = "11px sans-serif"; g.fillText("horizon", Math.max(4, X(-ex) + 4), Y(0) - 4);
  g.save(); g.beginPath(); g.rect(X(-ex), Y(ey), 2 * ex * s, 2 * ey * s); g.clip();
  let lastLabel = Infinity;
  for (const line of facts.floor) {  // nearest first
    const [[r0, u0], [r1, u1]] = line.pts;
    g.strokeStyle = "#b8aa8c"; g.setLineDash([4, 3]); g.beginPath(); g.moveTo(X(r0), Y(u0)); g.lineTo(X(r1), Y(u1)); g.stroke();
    g.setLineDash([]); g.fillStyle = "#6b6352";
    const y = Y(u0) + 4;
    if (y < c.height - 2 && lastLabel - y >= 11) { g.fillText(line.label, Math.min(X(r1), c.width) - 44, y); lastLabel = y; }
  }
  g.restore();
  g.strokeStyle = "#ccc"; g.strokeRect(X(-ex), Y(ey), 2 * ex * s, 2 * ey * s);
  const faces = [];
  for (const body of view) for (const t of body.tris)
    faces.push({name: body.name, t, z: (t[0][2] + t[1][2] + t[2][2]) / 3});
  faces.sort((a, b) => b.z - a.z);  // painter: far first
  for (const f of faces) {
    g.beginPath(); g.moveTo(X(f.t[0][0]), Y(f.t[0][1]));
    g.lineTo(X(f.t[1][0]), Y(f.t[1][1])); g.lineTo(X(f.t[2][0]), Y(f.t[2][1])); g.closePath();
    g.fillStyle = colourOf(f.name) + "cc"; g.fill(); g.strokeStyle = "#333"; g.lineWidth = 0.5; g.stroke(); }
  g.font = "12px sans-serif";
  const colours = {}, placed = [], bodies = [];
  for (const body of view) if (body.tris.length) {
    let top = Infinity, sum = 0, n = 0, z = 0;
    for (const t of body.tris) for (const p of t) { top = Math.min(top, Y(p[1])); sum += X(p[0]); z += p[2]; n++; }
    bodies.push({name: body.name, top, cx: sum / n, z: z / n}); }
  bodies.sort((a, b) => a.z - b.z);  // the nearest body keeps its label's place
  for (const body of bodies) {
    const w = g.measureText(body.name).width;
    const x = Math.max(2, Math.min(c.width - w - 2, body.cx - w / 2));
    let y = Math.max(12, body.top - 4);
    while (placed.some(([a, b, yy]) => x < b && a < x + w && Math.abs(yy - y) < 13)) y -= 13;  // no two labels on one another
    placed.push([x, x + w, y]);
    if (y < body.top - 6) {  // moved up: a leader line to its body
      g.strokeStyle = "#555"; g.lineWidth = 0.7; g.beginPath(); g.moveTo(body.cx, y + 2); g.lineTo(body.cx, body.top); g.stroke(); }
    g.fillStyle = "#222"; g.fillText(body.name, x, Math.max(12, y)); colours[body.name] = colourOf(body.name); }
  return {faces: faces.length, colours};
}
// Preference colours, the same on both pages: what the agent likes green, dislikes red, neutral grey;
// other agents it is neutral to blue, itself dark blue.
const PREF_COLOURS = {like: "#22a05a", dislike: "#d03a2a", neutral: "#8a8a8a", agent: "#3377aa", self: "#1f3f8f"};
function preferenceColour(q, qn, isAgent) {
  if (q === undefined || q === null || Math.abs(q - qn) < 1e-9) return isAgent ? PREF_COLOURS.agent : PREF_COLOURS.neutral;
  return q > qn ? PREF_COLOURS.like : PREF_COLOURS.dislike;
}
function preferenceWord(q, qn) { const d = q - qn; return Math.abs(d) < 1e-9 ? "neutral" :
  (d > 0 ? (d > 0.25 ? "likes a lot" : "likes") : (d < -0.25 ? "dislikes a lot" : "dislikes")); }
