"""Meshcat visualiser of the closed loop (DESIGN.md section 7).

Drawn once (geometry): the tube (semi-transparent triangle mesh around its centreline
and radius profile) and obstacles, the desired trajectory (a dark line). Moved every
publish by transforms and properties only, so that a Meshcat recording (and its
``StaticHtml`` replay) reproduces the run: the simulated robot's catheter (opaque green
chain of cylinders), the controller FE model's catheter (translucent blue chain), P (white
sphere) and its frame (P_x cyan, P_y blue, P_z grey), the measured tip (yellow sphere)
and its trace (a ring of small yellow dots, one every ``trace_period`` s), and the
estimated contact forces as arrows (cylinder shaft + ``MeshcatCone`` head, length
``arrow_scale`` m per N between ``arrow_min`` and ``arrow_max``) along the force on the
catheter, drawn from the catheter surface opposite the contact (so that the obstacle does
not hide them), coloured from magenta (0 N) to red (``force_ref`` N and above); their
friction (tangential) parts, when the contact set has them, as orange arrows of the same
scale from the same points.

Colours are chosen to be told apart from pixels (tests count them): catheter green
(hue 120), arrows magenta-red (hue 300-360), friction arrows orange (hue ~33), FE model
blue (hue ~215), trace yellow.

:func:`replay_html` is Meshcat's ``StaticHtml`` with three additions: the recording is
(re)started once every command is loaded, the controls panel is open, and a small legend
(catheter, FE model, tube, desired path, tip and trace, contact forces and their friction
parts) is drawn in the
page's corner with the colours used here.

Call Meshcat only from the thread that created it: Drake publishes from the
simulator's thread, the one that builds and advances the Diagram.
"""
from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Capsule, Cylinder, MeshcatCone, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import EventStatus, LeafSystem

from ..control.projection import ProjectionFrame
from .ports import ContactSet, Shape

__all__ = ["CatheterVisualizer", "CATHETER_RGBA", "FE_RGBA", "arrow_rgba", "replay_html", "LEGEND"]

CATHETER_RGBA = Rgba(0.1, 0.75, 0.1, 1.0)
FE_RGBA = Rgba(0.2, 0.45, 0.95, 0.35)
TIP_RGBA = Rgba(1.0, 0.9, 0.0, 1.0)
TUBE_RGBA = Rgba(0.6, 0.6, 0.65, 0.18)
PATH_RGBA = Rgba(0.05, 0.05, 0.05, 1.0)
OBSTACLE_RGBA = Rgba(0.55, 0.55, 0.6, 0.6)
FRICTION_RGBA = Rgba(1.0, 0.55, 0.0, 1.0)  # friction arrows: orange (hue ~33), apart from red, magenta and yellow


def _css(rgba: Rgba, alpha: float | None = None) -> str:
    a = rgba.a() if alpha is None else alpha
    return f"rgba({round(255 * rgba.r())}, {round(255 * rgba.g())}, {round(255 * rgba.b())}, {a:g})"


LEGEND = (  # (label, CSS background of its swatch)
    ("catheter (simulated robot)", _css(CATHETER_RGBA)),
    ("catheter (controller's FE model)", _css(FE_RGBA, 0.6)),
    ("tube / obstacles", _css(TUBE_RGBA, 0.7)),
    ("desired path", _css(PATH_RGBA)),
    ("measured tip and its trace", _css(TIP_RGBA)),
    ("contact forces (0 N magenta, 0.1 N and above red)", "linear-gradient(90deg, rgb(255, 0, 255), rgb(255, 0, 0))"),
    ("friction part of the contact forces", _css(FRICTION_RGBA)),
)

_REPLAY_ADDITIONS = """
<div id="catheter-drake-legend" style="position: fixed; left: 8px; bottom: 8px; z-index: 10;
     background: rgba(255, 255, 255, 0.85); padding: 6px 8px; border-radius: 4px;
     font: 12px sans-serif; color: #111; line-height: 18px;">
%s
</div>
<script>
  // Meshcat's viewer starts with its controls closed; open them, and play the recording
  // from its start once every command of this page has been handled.
  // The viewer's state is mirrored on <body data-*> for tools that read the page's DOM.
  function report() {
    document.body.dataset.controls = viewer.gui.closed ? "closed" : "open";
    document.body.dataset.animation = viewer.animator.playing ? "playing" : "stopped";
    document.body.dataset.tracks = String(viewer.animator.actions.length);
  }
  viewer.gui.open();
  (function start(tries) {
    if (viewer.animator.actions.length > 0) {
      viewer.animator.reset();
      viewer.animator.play();
    } else if (tries > 0) {
      setTimeout(function () { start(tries - 1); }, 100);
    }
    report();
  })(600);
</script>
"""


def replay_html(meshcat) -> str:
    """``meshcat.StaticHtml()`` of a published recording, playing on load, controls open,
    with the legend (module doc)."""
    html = meshcat.StaticHtml()
    rows = "\n".join(f'<div><span style="display: inline-block; width: 22px; height: 10px; margin-right: 6px; '
                     f'background: {css}; border: 1px solid #555;"></span>{label}</div>' for label, css in LEGEND)
    i = html.rfind("</body>")
    if i < 0:
        raise ValueError("Meshcat's StaticHtml has no </body>: cannot add the legend")
    return html[:i] + _REPLAY_ADDITIONS % rows + html[i:]


def arrow_rgba(force: float, force_ref: float) -> list[float]:
    """Arrow colour for a force (N): magenta at 0, red at ``force_ref`` and above."""
    c = float(np.clip(force / force_ref, 0.0, 1.0))
    return [1.0, 0.0, 1.0 - c, 1.0]


def _z_to(v: np.ndarray) -> RotationMatrix:
    """A rotation whose z axis is the unit vector v."""
    v = np.asarray(v, float)
    v = v / np.linalg.norm(v)
    ref = np.array([1.0, 0.0, 0.0]) if abs(v[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, v)
    x /= np.linalg.norm(x)
    y = np.cross(v, x)
    return RotationMatrix(np.column_stack([x, y, v]))


class CatheterVisualizer(LeafSystem):
    """Inputs ``fe_shape`` (Shape), ``contact_forces`` (ContactSet), ``projection``
    (ProjectionFrame), ``tip_position`` (3), ``tip_valid`` (1) and, optionally,
    ``plant_shape`` (Shape). Publishes at ``rate`` Hz, and also on initialisation."""

    def __init__(self, meshcat, environment=None, trajectory=None, rate: float = 20.0, n_segments: int = 25,
                 catheter_radius: float = 0.0035, max_arrows: int = 32, arrow_scale: float = 0.5,
                 arrow_min: float = 0.008, arrow_max: float = 0.03, force_ref: float = 0.1,
                 trace_period: float = 0.5, trace_dots: int = 300, with_plant_shape: bool = True,
                 prefix: str = "/catheter_drake"):
        super().__init__()
        self.mc = meshcat
        self.prefix = prefix
        self.n_seg = int(n_segments)
        self.r = float(catheter_radius)
        self.max_arrows = int(max_arrows)
        self.arrow_scale, self.arrow_min, self.arrow_max = float(arrow_scale), float(arrow_min), float(arrow_max)
        self.force_ref = float(force_ref)
        self.trace_period, self.trace_dots = float(trace_period), int(trace_dots)
        self._trace_k = 0
        self._shown: dict[str, bool] = {}  # arrow path -> visible, as last set (_visible)
        self._next_trace = 0.0
        self._ports = {
            "fe_shape": self.DeclareAbstractInputPort("fe_shape", AbstractValue.Make(Shape())),
            "contact_forces": self.DeclareAbstractInputPort("contact_forces", AbstractValue.Make(ContactSet())),
            "projection": self.DeclareAbstractInputPort("projection", AbstractValue.Make(
                ProjectionFrame(0.0, np.zeros(3), np.eye(3), np.zeros(3), np.zeros(2)))),
            "tip_position": self.DeclareVectorInputPort("tip_position", 3),
            "tip_valid": self.DeclareVectorInputPort("tip_valid", 1),
        }
        self.with_plant = with_plant_shape
        if with_plant_shape:
            self._ports["plant_shape"] = self.DeclareAbstractInputPort("plant_shape", AbstractValue.Make(Shape()))
        self.DeclarePeriodicPublishEvent(1.0 / float(rate), 0.0, self._publish)
        self.DeclareInitializationPublishEvent(self._publish)
        self._seg_len = None
        self._draw_static(environment, trajectory)

    # ------------------------------------------------------------------ static scene
    def _draw_static(self, env, traj):
        mc, P = self.mc, self.prefix
        mc.Delete(P)
        mc.SetProperty("/Grid", "visible", False)
        mc.SetProperty("/Axes", "visible", False)
        self._set_camera(env, traj)
        if env is not None and env.tube is not None:
            self._draw_tube(env.tube)
        if env is not None:
            for i, ob in enumerate(env.obstacle_specs if hasattr(env, "obstacle_specs") else getattr(env, "obstacles", [])):
                self._draw_obstacle(i, ob)
        if traj is not None:
            s = np.linspace(0.0, traj.length, 200)
            mc.SetLine(f"{P}/trajectory", np.asarray(traj.point(s), float).T, 2.0, PATH_RGBA)
        for name, rgba in (("plant", CATHETER_RGBA), ("fe_model", FE_RGBA)):
            if name == "plant" and not self.with_plant:
                continue
            for i in range(self.n_seg):
                mc.SetObject(f"{P}/{name}/seg{i}", Cylinder(self.r * (1.0 if name == "plant" else 1.08), 1.0), rgba)
        mc.SetObject(f"{P}/P/point", Sphere(0.0015), Rgba(1, 1, 1, 1))
        for k, (ax, rgba) in enumerate((("x", Rgba(0, 0.8, 0.8, 1)), ("y", Rgba(0.2, 0.2, 1, 1)),
                                        ("z", Rgba(0.5, 0.5, 0.5, 1)))):
            mc.SetObject(f"{P}/P/{ax}", Cylinder(0.0005, 0.01), rgba)
            R = _z_to(np.eye(3)[k])
            mc.SetTransform(f"{P}/P/{ax}", RigidTransform(R, R.matrix() @ [0, 0, 0.005]))
        mc.SetObject(f"{P}/tip", Sphere(0.0015), TIP_RGBA)
        for i in range(self.trace_dots):
            mc.SetObject(f"{P}/trace/d{i}", Sphere(0.0006), TIP_RGBA)
            mc.SetProperty(f"{P}/trace/d{i}", "visible", False)
        for i in range(self.max_arrows):
            a = f"{P}/contacts/a{i}"
            mc.SetObject(f"{a}/head", MeshcatCone(0.005, 0.0028, 0.0028), Rgba(*arrow_rgba(0.0, 1.0)))
            mc.SetObject(f"{a}/shaft", Cylinder(0.0012, 1.0), Rgba(*arrow_rgba(0.0, 1.0)))
            mc.SetProperty(a, "visible", False)
            a = f"{P}/friction/a{i}"
            mc.SetObject(f"{a}/head", MeshcatCone(0.005, 0.0028, 0.0028), FRICTION_RGBA)
            mc.SetObject(f"{a}/shaft", Cylinder(0.0012, 1.0), FRICTION_RGBA)
            mc.SetProperty(a, "visible", False)

    def _set_camera(self, env, traj):
        """Look at the scene's bounding box from -y (the XZ plane of the paper's Fig. 5)."""
        pts = [np.zeros(3)]
        if traj is not None:
            pts.append(np.asarray(traj.point(np.linspace(0, traj.length, 50)), float))
        if env is not None:
            for ob in getattr(env, "obstacle_specs", []):
                for k in ("a", "b", "center"):
                    if getattr(ob, k, None) is not None:
                        pts.append(np.asarray(getattr(ob, k), float)[None])
        pts = np.vstack(pts)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        lo[0] = max(lo[0], -0.02)
        hi[0] = min(hi[0], max(lo[0] + 0.12, 0.16))
        c = 0.5 * (lo + hi)
        span = float(max(hi[0] - lo[0], hi[2] - lo[2], 0.08))
        self.mc.SetCameraPose(c + np.array([0.0, -0.8 * span, 0.2 * span]), c)

    def _draw_tube(self, tube):
        c = tube.centreline
        n_s, n_t = 160, 24
        s = np.linspace(0.0, c.length, n_s)
        pts = np.asarray(c.point(s), float)
        F = np.asarray(c.frames(s), float)              # (n_s, 3, 3), columns P_x, P_y, P_z
        rad = np.asarray(tube.radius(s), float).reshape(-1)
        th = np.linspace(0.0, 2 * np.pi, n_t, endpoint=False)
        ring = np.cos(th)[None, :, None] * F[:, None, :, 1] + np.sin(th)[None, :, None] * F[:, None, :, 2]
        V = (pts[:, None, :] + rad[:, None, None] * ring).reshape(-1, 3)
        faces = []
        for i in range(n_s - 1):
            for j in range(n_t):
                a, b = i * n_t + j, i * n_t + (j + 1) % n_t
                faces += [[a, b, a + n_t], [b, b + n_t, a + n_t]]
        self.mc.SetTriangleMesh(f"{self.prefix}/environment/tube", V.T, np.asarray(faces, np.int32).T, TUBE_RGBA)

    def _draw_obstacle(self, i, ob):
        path = f"{self.prefix}/environment/obstacle{i}"
        rgba = OBSTACLE_RGBA
        kind = getattr(ob, "kind", None)
        if kind == "sphere":
            self.mc.SetObject(path, Sphere(ob.radius), rgba)
            self.mc.SetTransform(path, RigidTransform(np.asarray(ob.center, float)))
        elif kind == "capsule":
            a, b = np.asarray(ob.a, float), np.asarray(ob.b, float)
            L = float(np.linalg.norm(b - a))
            self.mc.SetObject(path, Capsule(ob.radius, L), rgba)
            self.mc.SetTransform(path, RigidTransform(_z_to(b - a), 0.5 * (a + b)))

    # ------------------------------------------------------------------ per publish
    def _chain(self, name, shape: Shape, t):
        p = np.asarray(shape.p, float)
        if p.shape[0] < 2:
            return
        idx = np.linspace(0, p.shape[0] - 1, self.n_seg + 1).round().astype(int)
        for i in range(self.n_seg):
            a, b = p[idx[i]], p[idx[i + 1]]
            d = b - a
            L = float(np.linalg.norm(d))
            if L <= 0:
                continue
            path = f"{self.prefix}/{name}/seg{i}"
            self.mc.SetTransform(path, RigidTransform(_z_to(d), 0.5 * (a + b)), t)
            self.mc.SetProperty(path, "scale", [1.0, 1.0, L], t)

    def _publish(self, context):
        t = context.get_time()
        P = self.prefix
        self._chain("fe_model", self._ports["fe_shape"].Eval(context), t)
        if self.with_plant:
            self._chain("plant", self._ports["plant_shape"].Eval(context), t)
        pf = self._ports["projection"].Eval(context)
        self.mc.SetTransform(f"{P}/P", RigidTransform(RotationMatrix(np.asarray(pf.frame, float)),
                                                       np.asarray(pf.P, float)), t)
        tip = np.asarray(self._ports["tip_position"].Eval(context), float)
        valid = float(self._ports["tip_valid"].Eval(context)[0]) > 0.5
        self.mc.SetTransform(f"{P}/tip", RigidTransform(tip), t)
        if valid and t >= self._next_trace - 1e-9:
            k = self._trace_k % self.trace_dots
            self.mc.SetTransform(f"{P}/trace/d{k}", RigidTransform(tip), t)
            self.mc.SetProperty(f"{P}/trace/d{k}", "visible", True, t)
            self._trace_k += 1
            self._next_trace = t + self.trace_period
        cs = self._ports["contact_forces"].Eval(context)
        n = min(cs.count, self.max_arrows)
        for i in range(self.max_arrows):
            a = f"{P}/contacts/a{i}"
            if i >= n or cs.magnitudes[i] <= 0:
                self._visible(a, False, t)
                continue
            f = float(cs.magnitudes[i])
            self._draw_arrow(a, cs, i, np.asarray(cs.normals[i], float), f, t)
            rgba = arrow_rgba(f, self.force_ref)
            self.mc.SetProperty(f"{a}/shaft/<object>", "color", rgba, t)
            self.mc.SetProperty(f"{a}/head/<object>", "color", rgba, t)
        self._draw_friction(cs, n, t)
        return EventStatus.Succeeded()

    def _draw_friction(self, cs, n: int, t: float) -> None:
        """The tangential parts as arrows of their own colour, from the same surface point
        as the normal ones, along the friction force on the catheter (same length scale)."""
        ft = cs.friction_forces
        for i in range(self.max_arrows):
            a = f"{self.prefix}/friction/a{i}"
            f = float(np.linalg.norm(ft[i])) if i < n else 0.0
            if f <= 0.0:
                self._visible(a, False, t)
                continue
            self._draw_arrow(a, cs, i, ft[i] / f, f, t)

    def _draw_arrow(self, a: str, cs, i: int, direction: np.ndarray, force: float, t: float) -> None:
        """Show arrow ``a`` along the unit ``direction``, its length ``arrow_scale`` per N of
        ``force`` (clipped), from contact i's surface point away from the contact (so that the
        obstacle does not hide it)."""
        L = float(np.clip(self.arrow_scale * force, self.arrow_min, self.arrow_max))
        tail = np.asarray(cs.points[i], float) + self.r * np.asarray(cs.normals[i], float)
        self.mc.SetTransform(a, RigidTransform(_z_to(direction), tail), t)
        self.mc.SetTransform(f"{a}/shaft", RigidTransform([0.0, 0.0, 0.5 * L]), t)
        self.mc.SetProperty(f"{a}/shaft", "scale", [1.0, 1.0, L], t)
        self.mc.SetTransform(f"{a}/head", RigidTransform(RotationMatrix.MakeXRotation(np.pi), [0.0, 0.0, L + 0.005]), t)
        self._visible(a, True, t)

    def _visible(self, path: str, visible: bool, t: float) -> None:
        """Set an arrow's visibility only when it changes: a hidden arrow stays hidden
        without a keyframe per publish (the recording, hence the HTML replay, would
        otherwise grow by every arrow at every frame)."""
        if self._shown.get(path, False) != visible:
            self.mc.SetProperty(path, "visible", visible, t)
            self._shown[path] = visible
