/* sepengine run page: the interactive 3-D view of both bodies' envelopes at the moment of minimum
   clearance (issue 15).  Self-hosted and self-contained: no library, nothing fetched but the run's
   own scene (GET /v1/runs/{id}/clearance/scene, CBI frame, metres).

   Drawing: a 2-D canvas and the painter's algorithm - every triangle projected orthographically,
   sorted far to near and filled with flat two-sided Lambert shading - so it needs no WebGL.  The
   closest points and their segment are drawn last, over the bodies, so a gap of millimetres
   between metre-sized shapes is never hidden; the distance is labelled with its unit.
   Interaction: drag (or the arrow keys) rotates about the closest points, the wheel (or + and -)
   zooms about them, a double click (or 0) goes back to the first view: the side view, the spent
   body's roll axis across and the closest points' lateral direction up, as the side-view plot.
   Without script or a 2-D canvas the figure keeps its server-written text. */
(function () {
  "use strict";

  // Okabe-Ito blue and orange: told apart with every common colour-vision deficiency
  var BODY_RGB = { ongoing: [0, 114, 178], spent: [230, 159, 0] };
  var LIGHT = normalize([0.35, 0.55, 0.75]); // in view axes: from upper right, in front
  var BACKGROUND = "#ffffff";

  function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
  function scale(a, s) { return [a[0] * s, a[1] * s, a[2] * s]; }
  function normalize(a) { var n = Math.sqrt(dot(a, a)); return n > 0 ? scale(a, 1 / n) : [0, 0, 0]; }
  // rows of a 3x3 matrix times a vector; m3 x m3
  function apply(m, v) { return [dot(m[0], v), dot(m[1], v), dot(m[2], v)]; }
  function mul(a, b) {
    var bt = [[b[0][0], b[1][0], b[2][0]], [b[0][1], b[1][1], b[2][1]], [b[0][2], b[1][2], b[2][2]]];
    return [0, 1, 2].map(function (i) { return [dot(a[i], bt[0]), dot(a[i], bt[1]), dot(a[i], bt[2])]; });
  }
  function rotX(t) { var c = Math.cos(t), s = Math.sin(t); return [[1, 0, 0], [0, c, -s], [0, s, c]]; }
  function rotY(t) { var c = Math.cos(t), s = Math.sin(t); return [[c, 0, s], [0, 1, 0], [-s, 0, c]]; }

  function formatDistance(d) {
    return Math.abs(d) < 1 ? (1000 * d).toFixed(2) + " mm" : d.toFixed(3) + " m";
  }

  function Viewer(figure, canvas, scene) {
    this.figure = figure;
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.scene = scene;
    var pts = [], faces = [];
    scene.bodies.forEach(function (body) {
      body.shapes.forEach(function (shape) {
        var base = pts.length;
        shape.vertices_m.forEach(function (v) { pts.push(v); });
        shape.faces.forEach(function (f) { faces.push([base + f[0], base + f[1], base + f[2], body.body]); });
      });
    });
    var lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    pts.forEach(function (p) { for (var i = 0; i < 3; i++) { lo[i] = Math.min(lo[i], p[i]); hi[i] = Math.max(hi[i], p[i]); } });
    var size = Math.sqrt(dot(sub(hi, lo), sub(hi, lo))) || 1;
    // The painter's algorithm sorts whole triangles by their centroid, which misorders a long sliver
    // (a cylinder's side) against a small neighbour: bisect every edge longer than a tenth of
    // the scene, so that no triangle spans much of it (a few thousand triangles more at most).
    var tris = [], limit = size / 10, budget = 60000;
    function split(t) {
      var e = [[0, 1], [1, 2], [2, 0]].map(function (ij) {
        var d = sub(pts[t[ij[1]]], pts[t[ij[0]]]);
        return dot(d, d);
      });
      var m = e.indexOf(Math.max(e[0], e[1], e[2]));
      if (e[m] <= limit * limit || tris.length + faces.length > budget) { tris.push(t); return; }
      var a = t[m], b = t[(m + 1) % 3], c = t[(m + 2) % 3];
      pts.push(scale([pts[a][0] + pts[b][0], pts[a][1] + pts[b][1], pts[a][2] + pts[b][2]], 0.5));
      var mid = pts.length - 1;
      split([a, mid, c, t[3]]);
      split([mid, b, c, t[3]]);
    }
    faces.forEach(split);
    this.points = pts;
    this.triangles = tris;
    // world normals once; the view rotation turns them (orthographic: no per-frame cross products)
    this.normals = tris.map(function (t) {
      return normalize(cross(sub(pts[t[1]], pts[t[0]]), sub(pts[t[2]], pts[t[0]])));
    });
    var wa = scene.witness.ongoing.point_m, wb = scene.witness.spent.point_m;
    this.witness = [wa, wb];
    // rotation and zoom keep the closest points where they are on the canvas
    this.pivot = scale([wa[0] + wb[0], wa[1] + wb[1], wa[2] + wb[2]], 0.5);
    this.reset();
  }

  Viewer.prototype.reset = function () {
    // the side view: the spent body's roll axis (third column of body -> CBI) across, the closest
    // points' direction from that axis up
    var spent = this.scene.bodies.filter(function (b) { return b.body === "spent"; })[0];
    var r = spent.rotation_body_to_cbi;
    var axis = normalize([r[0][2], r[1][2], r[2][2]]);
    var w = sub(this.pivot, spent.cg_m);
    var up = normalize(sub(w, scale(axis, dot(w, axis))));
    if (dot(up, up) === 0) { up = normalize(cross(axis, Math.abs(axis[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0])); }
    this.rot = [axis, up, cross(axis, up)]; // rows: the view's x (right), y (up), z (toward the eye)
    // fit the whole scene, centred; the pivot's place on the canvas (the anchor) follows from it
    var rot = this.rot, pivot = this.pivot, x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
    this.points.forEach(function (p) {
      var v = apply(rot, sub(p, pivot));
      x0 = Math.min(x0, v[0]); x1 = Math.max(x1, v[0]); y0 = Math.min(y0, v[1]); y1 = Math.max(y1, v[1]);
    });
    var cw = this.canvas.width, ch = this.canvas.height;
    this.fit = 0.85 * Math.min(cw / Math.max(x1 - x0, 1e-9), ch / Math.max(y1 - y0, 1e-9));
    this.anchor = [cw / 2 - this.fit * 0.5 * (x0 + x1), ch / 2 + this.fit * 0.5 * (y0 + y1)];
    this.zoom = 1;
    this.draw();
  };

  Viewer.prototype.pixelsPerMetre = function () {
    return this.zoom * this.fit;
  };

  Viewer.prototype.draw = function () {
    var ctx = this.ctx, cw = this.canvas.width, ch = this.canvas.height;
    var dpr = this.canvas.width / (this.canvas.clientWidth || this.canvas.width);
    var k = this.pixelsPerMetre(), rot = this.rot, pivot = this.pivot;
    var n = this.points.length, sx = new Float64Array(n), sy = new Float64Array(n), sz = new Float64Array(n);
    for (var i = 0; i < n; i++) {
      var v = apply(rot, sub(this.points[i], pivot));
      sx[i] = this.anchor[0] + k * v[0];
      sy[i] = this.anchor[1] - k * v[1];
      sz[i] = v[2];
    }
    var tris = this.triangles, m = tris.length, depth = new Float64Array(m), order = new Array(m);
    for (var j = 0; j < m; j++) {
      var t = tris[j];
      depth[j] = sz[t[0]] + sz[t[1]] + sz[t[2]];
      order[j] = j;
    }
    order.sort(function (a, b) { return depth[a] - depth[b]; }); // far (small z) first
    ctx.fillStyle = BACKGROUND;
    ctx.fillRect(0, 0, cw, ch);
    ctx.lineJoin = "round";
    ctx.lineWidth = 1;
    for (var q = 0; q < m; q++) {
      var idx = order[q], tr = tris[idx];
      var shade = 0.3 + 0.7 * Math.abs(dot(apply(rot, this.normals[idx]), LIGHT)); // two-sided
      var rgb = BODY_RGB[tr[3]];
      var col = "rgb(" + Math.round(rgb[0] * shade) + "," + Math.round(rgb[1] * shade) + "," +
        Math.round(rgb[2] * shade) + ")";
      ctx.fillStyle = col;
      ctx.strokeStyle = col; // the stroke closes the hairline seams between neighbouring fills
      ctx.beginPath();
      ctx.moveTo(sx[tr[0]], sy[tr[0]]);
      ctx.lineTo(sx[tr[1]], sy[tr[1]]);
      ctx.lineTo(sx[tr[2]], sy[tr[2]]);
      ctx.closePath();
      ctx.fill();
      ctx.stroke();
    }
    this.drawWitness(ctx, k, dpr);
    this.drawLegend(ctx, dpr);
  };

  Viewer.prototype.drawWitness = function (ctx, k, dpr) {
    var rot = this.rot, pivot = this.pivot, anchor = this.anchor;
    var p = this.witness.map(function (w) {
      var v = apply(rot, sub(w, pivot));
      return [anchor[0] + k * v[0], anchor[1] - k * v[1]];
    });
    ctx.lineCap = "round";
    ctx.strokeStyle = "#ffffff";
    ctx.lineWidth = 5 * dpr;
    ctx.beginPath(); ctx.moveTo(p[0][0], p[0][1]); ctx.lineTo(p[1][0], p[1][1]); ctx.stroke();
    ctx.strokeStyle = "#000000";
    ctx.lineWidth = 2 * dpr;
    ctx.beginPath(); ctx.moveTo(p[0][0], p[0][1]); ctx.lineTo(p[1][0], p[1][1]); ctx.stroke();
    p.forEach(function (q) {
      ctx.beginPath();
      ctx.arc(q[0], q[1], 4 * dpr, 0, 2 * Math.PI);
      ctx.fillStyle = "#000000";
      ctx.fill();
      ctx.strokeStyle = "#ffffff";
      ctx.lineWidth = 1.5 * dpr;
      ctx.stroke();
    });
    var label = formatDistance(this.scene.distance_m);
    ctx.font = (13 * dpr) + "px system-ui, sans-serif";
    var tw = ctx.measureText(label).width, x = (p[0][0] + p[1][0]) / 2 + 14 * dpr, y = (p[0][1] + p[1][1]) / 2 - 14 * dpr;
    ctx.fillStyle = "rgba(255,255,255,0.9)";
    ctx.fillRect(x - 4 * dpr, y - 13 * dpr, tw + 8 * dpr, 18 * dpr);
    ctx.fillStyle = "#000000";
    ctx.fillText(label, x, y);
  };

  Viewer.prototype.drawLegend = function (ctx, dpr) {
    var s = this.scene, lines = [
      ["ongoing", "ongoing body"], ["spent", "spent body"],
      [null, "closest points: " + formatDistance(s.distance_m) + " at t = " + s.time_s.toFixed(4) + " s (" +
        s.witness.ongoing.shape + " / " + s.witness.spent.shape + ")"],
    ];
    ctx.font = (12 * dpr) + "px system-ui, sans-serif";
    lines.forEach(function (line, i) {
      var y = (18 + 17 * i) * dpr;
      if (line[0]) {
        var c = BODY_RGB[line[0]];
        ctx.fillStyle = "rgb(" + c.join(",") + ")";
        ctx.fillRect(10 * dpr, y - 10 * dpr, 12 * dpr, 12 * dpr);
      } else {
        ctx.fillStyle = "#000000";
        ctx.fillRect(10 * dpr, y - 5 * dpr, 12 * dpr, 2 * dpr);
      }
      ctx.fillStyle = "#1d2329";
      ctx.fillText(line[1], 28 * dpr, y);
    });
    ctx.fillStyle = "#5b6670";
    ctx.fillText("frame CBI, orthographic; drag: rotate, wheel: zoom, double-click: reset", 10 * dpr,
      this.canvas.height - 10 * dpr);
  };

  Viewer.prototype.rotate = function (dx, dy) {
    this.rot = mul(mul(rotY(dx), rotX(dy)), this.rot);
    this.draw();
  };

  Viewer.prototype.zoomBy = function (f) {
    this.zoom = Math.min(1e5, Math.max(0.1, this.zoom * f));
    this.draw();
  };

  Viewer.prototype.listen = function () {
    var self = this, canvas = this.canvas, last = null, pending = null;
    canvas.addEventListener("pointerdown", function (e) {
      last = [e.clientX, e.clientY];
      canvas.setPointerCapture(e.pointerId);
      canvas.style.cursor = "grabbing";
    });
    canvas.addEventListener("pointermove", function (e) {
      if (!last) { return; }
      var dx = e.clientX - last[0], dy = e.clientY - last[1];
      last = [e.clientX, e.clientY];
      pending = pending ? [pending[0] + dx, pending[1] + dy] : [dx, dy];
      window.requestAnimationFrame(function () {
        if (pending) { var d = pending; pending = null; self.rotate(0.01 * d[0], 0.01 * d[1]); }
      });
    });
    function end() { last = null; canvas.style.cursor = "grab"; }
    canvas.addEventListener("pointerup", end);
    canvas.addEventListener("pointercancel", end);
    canvas.addEventListener("wheel", function (e) {
      e.preventDefault();
      self.zoomBy(Math.exp(-0.0015 * e.deltaY));
    }, { passive: false });
    canvas.addEventListener("dblclick", function () { self.reset(); });
    canvas.addEventListener("keydown", function (e) {
      var keys = { ArrowLeft: [-0.1, 0], ArrowRight: [0.1, 0], ArrowUp: [0, -0.1], ArrowDown: [0, 0.1] };
      if (keys[e.key]) { self.rotate(keys[e.key][0], keys[e.key][1]); } else if (e.key === "+" || e.key === "=") {
        self.zoomBy(1.25);
      } else if (e.key === "-") { self.zoomBy(0.8); } else if (e.key === "0") { self.reset(); } else { return; }
      e.preventDefault();
    });
  };

  function start(figure) {
    var canvas = document.createElement("canvas");
    if (!canvas.getContext || !canvas.getContext("2d")) { return; } // keep the text
    var cssWidth = Math.min(900, figure.parentElement.clientWidth || 900), cssHeight = Math.round(cssWidth * 0.6);
    var dpr = window.devicePixelRatio || 1;
    canvas.width = Math.round(cssWidth * dpr);
    canvas.height = Math.round(cssHeight * dpr);
    canvas.style.width = cssWidth + "px";
    canvas.style.height = cssHeight + "px";
    canvas.tabIndex = 0;
    canvas.setAttribute("role", "img");
    canvas.setAttribute("aria-label", "interactive 3-D view of the envelopes at the minimum clearance");
    figure.setAttribute("data-state", "loading");
    fetch(figure.getAttribute("data-scene-url"), { credentials: "same-origin" }).then(function (r) {
      if (!r.ok) { throw new Error("the scene could not be loaded (HTTP " + r.status + ")"); }
      return r.json();
    }).then(function (scene) {
      figure.insertBefore(canvas, figure.firstChild);
      var viewer = new Viewer(figure, canvas, scene);
      viewer.listen();
      figure.viewer = viewer;
      var fallback = figure.querySelector(".scene3d-fallback");
      if (fallback) { fallback.hidden = true; }
      figure.setAttribute("data-state", "ready");
    }).catch(function (err) {
      var note = document.createElement("p");
      note.className = "error";
      note.textContent = "3-D view: " + err.message;
      figure.appendChild(note);
      figure.setAttribute("data-state", "error");
    });
  }

  Array.prototype.forEach.call(document.querySelectorAll("figure[data-scene-url]"), start);
})();
