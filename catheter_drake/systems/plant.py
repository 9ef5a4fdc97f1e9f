"""The simulated robot: a second FE model (deliberately mismatched), stepper drives and a
tracker model, exposing the plant ports of DESIGN.md section 5.

* :class:`FEPlantSystem`: the "real" catheter. Each period (``plant.rate``) one
  :meth:`FEModel.step` with position-controlled cables (unilateral cables and contacts
  as one LCP) at the drives' actual cable displacements and insertion. Discrete state:
  the beam state, tangent hints and the last contacts (:class:`~.codec.BeamCodec`).
  With ``plant.parallel`` the step is computed one period ahead on the second core (see
  the class doc): the same inputs and the same result, only sooner.
* :class:`StepperDrives`: four cable axes and the insertion axis as stepper motors:
  commands quantised to whole steps (``drives.cable_step`` / ``insertion_step`` m) and
  followed at most at ``*_max_speed`` (m/s), one update per plant period.
* :class:`TrackerModel`: samples the true tip at ``tracker.rate`` Hz, adds isotropic
  Gaussian noise of 3D RMS ``noise_rms`` (per axis sigma = noise_rms / sqrt 3), delays
  by ``latency`` (rounded to whole tracker periods) and drops a frame with probability
  ``drop_probability`` (then ``tip_valid`` = 0 and ``tip_position`` holds the last valid
  sample). The random numbers are a pure function of (seed, frame index), so the
  Context alone determines the output.

:func:`add_simulated_plant` wires it into a builder and returns its ports by the shared
names (:class:`~.ports.PlantPorts`); the station (:func:`~.station.add_plant`) chooses
between it and the hardware plant (:mod:`.hardware`).

Units: SI, world frame.
"""
from __future__ import annotations

import functools
import math
import multiprocessing
import weakref

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import PassThrough

from ..fem.model import FEModel, Inputs, ModelError
from ..scenario import Scenario
from .codec import BeamCodec
from .ports import N_CABLES, ContactSet, PlantPorts, Shape
from .worker import start_worker, stop_worker

__all__ = ["FEPlantSystem", "StepperDrives", "TrackerModel", "add_simulated_plant", "plant_model"]


def plant_model(scenario: Scenario) -> FEModel:
    """The simulated robot's FE model: plant catheter (with the mismatch) in the plant's
    environment (``plant.environment``, default the scenario's)."""
    return FEModel.from_spec(scenario.plant_catheter_spec(), scenario.plant_environment())


class FEPlantSystem(LeafSystem):
    """The simulated catheter (FE model with position-controlled cables).

    Inputs ``cable_displacement`` (4, m, pulling positive), ``insertion`` (1, m): the
    drives' actual positions. Outputs ``true_tip_position`` (3, m), ``shape``
    (:class:`Shape`), ``contact_forces`` (:class:`ContactSet`, the "real" forces),
    ``step_failures`` (1: steps that failed and left the state unchanged).

    Parallel stepping (``drives`` given): the step taken at t_k only depends on the FE
    state after t_(k-1) and on the drives' state after t_(k-1), and the latter follows
    from their state and command at t_(k-1) (:meth:`StepperDrives.next_state`). So right
    after its update at t_(k-1) this system sends both to a worker process (forked, the
    model copied), which computes the t_k step while the controller's FE loop runs here.
    At t_k the worker's result is used only if the Context holds exactly (bit for bit) the
    state and inputs it was computed for; otherwise, or if the worker fails, the step is
    computed here as without parallelism. Extra inputs ``cable_command`` (4, m) and
    ``insertion_command`` (1, m): the drives' commands, for the prediction.
    """

    def __init__(self, model: FEModel, period: float, max_contacts: int = 32, initial_insertion: float = 0.0,
                 drives: "StepperDrives | None" = None):
        super().__init__()
        self.model = model
        self.codec = BeamCodec(model, max_contacts)
        self.period = float(period)
        self.drives = drives
        self._u = self.DeclareVectorInputPort("cable_displacement", model.n_cables)
        self._ins = self.DeclareVectorInputPort("insertion", 1)
        if drives is not None:
            self._cmd = self.DeclareVectorInputPort("cable_command", model.n_cables)
            self._ins_cmd = self.DeclareVectorInputPort("insertion_command", 1)
        v0 = np.zeros(self.codec.size + 1)
        self.codec.pack_state(v0, model.rest_state(initial_insertion))
        self._xi = self.DeclareDiscreteState(v0)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        xd = {self.xd_ticket()}
        self.DeclareVectorOutputPort("true_tip_position", 3, self._calc_tip, xd)
        self.DeclareAbstractOutputPort("shape", lambda: Value(Shape()), self._calc_shape, xd)
        self.DeclareAbstractOutputPort("contact_forces", lambda: Value(ContactSet()), self._calc_contacts, xd)
        self.DeclareVectorOutputPort("step_failures", 1, self._calc_failures, xd)
        self._worker = None          # (connection, process) once started
        self._pending = None         # (state vector, cable (a,), insertion) sent to the worker
        self.parallel_hits = 0       # steps taken from the worker / computed here
        self.parallel_misses = 0

    # ------------------------------------------------------------------ the step
    def _step_into(self, out: np.ndarray, v: np.ndarray, u: np.ndarray, ins: float) -> None:
        """out <- the state vector after one step from v with drives at (u, ins)."""
        out[:] = v
        try:
            r = self.model.step(self.codec.state(v), Inputs(insertion=ins, cable_displacements=u))
            ok = bool(np.all(np.isfinite(r.state.p))) and bool(np.all(np.isfinite(r.state.R)))
        except (ModelError, np.linalg.LinAlgError, ValueError, ArithmeticError):
            ok = False
        if not ok:
            out[-1] = v[-1] + 1
            return
        self.codec.pack_state(out, r.state)
        self.codec.pack_contacts(out, r.contacts.point, r.contacts.normal, r.lam_c, r.contact_tangential)

    def _update(self, context, discrete_state):
        v = np.array(context.get_discrete_state(self._xi).get_value())
        u = np.array(self._u.Eval(context), float)
        ins = float(self._ins.Eval(context)[0])
        out = discrete_state.get_mutable_vector(self._xi).get_mutable_value()
        if not self._take_pending(out, v, u, ins):
            self._step_into(out, v, u, ins)
        if self.drives is not None:
            nxt = self.drives.next_state(np.concatenate([u, [ins]]),
                                         np.concatenate([self._cmd.Eval(context), self._ins_cmd.Eval(context)]))
            self._submit(np.array(out), nxt[:-1], float(nxt[-1]))
        return EventStatus.Succeeded()

    # ------------------------------------------------------------------ the worker
    def _submit(self, v, u, ins) -> None:
        if self._worker is False:
            return
        if self._worker is None:
            try:
                conn, proc = start_worker(functools.partial(_plant_step, self), "plant-fe-step", raw=True)
            except (OSError, ValueError):
                self._worker = False  # no worker on this machine: every step is computed here
                return
            self._worker = (conn, proc)
            self._reply = np.empty(v.size)
            weakref.finalize(self, stop_worker, conn, proc, 1.0, True)
        try:   # request: [state vector | cable (a,) | insertion] as float64 bytes
            self._worker[0].send_bytes(np.concatenate((v, u, (ins,))))
            self._pending = (v, u, ins)
        except (OSError, ValueError, BrokenPipeError):
            self._drop_worker()

    def _take_pending(self, out, v, u, ins) -> bool:
        """Copy the worker's result into ``out`` if it was computed for exactly (v, u, ins)."""
        if self._pending is None:
            return False
        pv, pu, pins = self._pending
        self._pending = None
        try:
            if not self._worker[0].poll(30.0):
                raise TimeoutError("plant worker silent for 30 s")
            n = self._worker[0].recv_bytes_into(self._reply)   # 0: the worker's "compute it yourself"
        except (OSError, EOFError, TimeoutError, multiprocessing.BufferTooShort):
            self._drop_worker()
            return False
        if not n or not (pins == ins and np.array_equal(pu, u) and np.array_equal(pv, v)):
            self.parallel_misses += 1
            return False
        out[:] = self._reply
        self.parallel_hits += 1
        return True

    def _drop_worker(self) -> None:
        if self._worker:
            stop_worker(*self._worker, raw=True)
        self._worker, self._pending = False, None

    # ------------------------------------------------------------------ outputs
    def _v(self, context):
        return context.get_discrete_state(self._xi).get_value()

    def _calc_tip(self, context, output):
        output.SetFromVector(self.model.tip_position(self.codec.state(self._v(context))))

    def _calc_shape(self, context, output):
        v = self._v(context)
        s = self.codec.state(v)
        output.set_value(Shape(s.p, s.R, self.model.tip_position(s)))

    def _calc_contacts(self, context, output):
        output.set_value(self.codec.contacts(self._v(context)))

    def _calc_failures(self, context, output):
        output.SetFromVector([self._v(context)[-1]])


def _plant_step(system: FEPlantSystem, msg: bytes):
    """Worker side: the next state vector for the request [state vector | cable (a,) |
    insertion] (float64 bytes), or None when the step raised something
    :meth:`FEPlantSystem._step_into` does not catch (the parent then computes that step
    itself and meets the same error)."""
    req = np.frombuffer(msg, float).copy()   # (writeable, as the kernels take every array)
    a = system.model.n_cables
    v, u, ins = req[:-1 - a], req[-1 - a:-1], float(req[-1])
    out = np.empty_like(v)
    try:
        system._step_into(out, v, u, ins)
    except Exception:  # noqa: BLE001 - reported to the parent as "compute it yourself"
        return None
    return out


def _steps(v: float, step: float) -> float:
    """``v`` rounded to whole ``step`` (half to even; the sign of a zero kept), as
    np.round(v / step) * step; ``v`` itself when ``step`` is 0."""
    if not step > 0:
        return v
    q = v / step
    return (math.copysign(round(q), q) if abs(q) < 2.0 ** 52 else q) * step


class StepperDrives(LeafSystem):
    """Cable and insertion stepper axes: quantisation to whole steps and speed limits.

    Inputs ``cable_displacement`` (4, m) and ``insertion`` (1, m) commands; outputs
    ``cable_displacement`` (4) and ``insertion`` (1): the axes' actual positions (m).
    """

    def __init__(self, period: float, cable_step: float, cable_max_speed: float, insertion_step: float,
                 insertion_max_speed: float, initial_insertion: float = 0.0, n_cables: int = N_CABLES):
        super().__init__()
        self.n = int(n_cables)
        self.period = float(period)
        self.step = np.array([cable_step] * self.n + [insertion_step], float)
        self.vmax = np.array([cable_max_speed] * self.n + [insertion_max_speed], float)
        # Per-period constants of next_state: the largest move, whole steps per period at
        # most (never zero: at least one step can always be made); as Python floats, for
        # the per-axis arithmetic of next_state (5 axes: numpy's per-call cost dominated).
        pos = self.step > 0
        dmax = self.vmax * self.period
        dmax = np.where(pos, np.maximum(np.floor(dmax / np.where(pos, self.step, 1.0)), 1.0) * self.step, dmax)
        self._axes = tuple(zip(self.step.tolist(), dmax.tolist()))
        self._u = self.DeclareVectorInputPort("cable_displacement", self.n)
        self._ins = self.DeclareVectorInputPort("insertion", 1)
        x0 = np.zeros(self.n + 1)
        x0[-1] = self._quantise(np.array([initial_insertion]), self.step[-1:])[0]
        # Two state groups, cables and insertion, each its own output port: evaluated by
        # Drake itself, no Python call per evaluation (the plant reads both every period).
        self._xc = self.DeclareDiscreteState(x0[:self.n])
        self._xi = self.DeclareDiscreteState(x0[self.n:])
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self.DeclareStateOutputPort("cable_displacement", self._xc)
        self.DeclareStateOutputPort("insertion", self._xi)

    @staticmethod
    def _quantise(x, step):
        return np.where(step > 0, np.round(x / np.where(step > 0, step, 1.0)) * step, x)

    def _xv(self, context):
        """The axis positions (a + 1) in the Context: cables, then insertion."""
        return np.concatenate((context.get_discrete_state(self._xc).get_value(),
                               context.get_discrete_state(self._xi).get_value()))

    def next_state(self, x: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        """Axis positions after one period from ``x`` (a + 1) under command ``cmd`` (a + 1):
        per axis, the command quantised to whole steps, approached by at most the period's
        largest move, the result quantised (an axis with step 0 is not quantised). A
        non-finite command holds the position."""
        xs, cs = np.asarray(x, float).tolist(), np.asarray(cmd, float).tolist()
        if not all(map(math.isfinite, cs)):
            return np.array(xs)
        out = []
        for xi, ci, (st, dm) in zip(xs, cs, self._axes):
            d = _steps(ci, st) - xi
            out.append(_steps(xi + (dm if d > dm else -dm if d < -dm else d), st))
        return np.array(out)

    def _update(self, context, discrete_state):
        cmd = np.concatenate([self._u.Eval(context), self._ins.Eval(context)])
        x = self.next_state(self._xv(context), cmd)
        discrete_state.get_mutable_vector(self._xc).SetFromVector(x[:self.n])
        discrete_state.get_mutable_vector(self._xi).SetFromVector(x[self.n:])
        return EventStatus.Succeeded()


class TrackerModel(LeafSystem):
    """Electromagnetic tracker: rate, latency (whole periods), noise, dropped frames.

    Input ``true_tip_position`` (3, m); outputs ``tip_position`` (3, m) and ``tip_valid``
    (1: 1.0 valid, 0.0 dropped or not yet available).
    """

    def __init__(self, rate: float, latency: float = 0.0, noise_rms: float = 0.0, drop_probability: float = 0.0,
                 seed: int = 0, initial_tip=(0.0, 0.0, 0.0)):
        super().__init__()
        self.period = 1.0 / float(rate)
        self.delay = int(round(float(latency) * float(rate)))
        self.sigma = float(noise_rms) / math.sqrt(3.0)
        self.drop = float(drop_probability)
        self.seed = int(seed)
        self._in = self.DeclareVectorInputPort("true_tip_position", 3)
        # state: [frame index k, buffer (delay+1) x (xyz, valid), output xyz, output valid]
        nb = self.delay + 1
        x0 = np.zeros(1 + 4 * nb + 4)
        x0[-4:-1] = initial_tip
        self._nb = nb
        self._x = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        xd = {self.xd_ticket()}
        self.DeclareVectorOutputPort("tip_position", 3, lambda c, o: o.SetFromVector(self._xv(c)[-4:-1]), xd)
        self.DeclareVectorOutputPort("tip_valid", 1, lambda c, o: o.SetFromVector(self._xv(c)[-1:]), xd)

    def _xv(self, context):
        return context.get_discrete_state(self._x).get_value()

    def _update(self, context, discrete_state):
        x = np.array(self._xv(context))
        k = int(x[0])
        rng = np.random.default_rng([self.seed, k])
        noise = rng.normal(0.0, self.sigma, 3) if self.sigma > 0 else np.zeros(3)
        dropped = self.drop > 0 and rng.random() < self.drop
        sample = np.concatenate([np.asarray(self._in.Eval(context), float) + noise, [0.0 if dropped else 1.0]])
        buf = x[1:1 + 4 * self._nb].reshape(self._nb, 4)
        buf = np.vstack([buf[1:], sample])            # oldest first
        out = buf[0] if k >= self.delay else np.concatenate([x[-4:-1], [0.0]])
        x[0] = k + 1
        x[1:1 + 4 * self._nb] = buf.ravel()
        if out[3] > 0.5:
            x[-4:] = out
        else:
            x[-1] = 0.0                                # hold the last valid position
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)
        return EventStatus.Succeeded()


def add_simulated_plant(builder: DiagramBuilder, scenario: Scenario,
                        initial_insertion: float | None = None) -> PlantPorts:
    """Add the simulated robot to ``builder``; ports keyed by the shared names."""
    ins0 = scenario.insertion.value(0.0) if initial_insertion is None else initial_insertion
    ps = scenario.plant
    model = plant_model(scenario)
    h = 1.0 / ps.rate
    d = ps.drives
    drives = builder.AddNamedSystem("plant_drives", StepperDrives(h, d.cable_step, d.cable_max_speed,
                                                                  d.insertion_step, d.insertion_max_speed, ins0,
                                                                  model.n_cables))
    fe = builder.AddNamedSystem("plant_fe", FEPlantSystem(model, h, ps.max_contacts, ins0,
                                                          drives if ps.parallel else None))
    cable_in, ins_in = drives.GetInputPort("cable_displacement"), drives.GetInputPort("insertion")
    if ps.parallel:  # the commands go to the drives and, for the prediction, to the FE plant
        cmd = builder.AddNamedSystem("plant_cable_command", PassThrough(model.n_cables))
        icmd = builder.AddNamedSystem("plant_insertion_command", PassThrough(1))
        builder.Connect(cmd.get_output_port(), cable_in)
        builder.Connect(icmd.get_output_port(), ins_in)
        builder.Connect(cmd.get_output_port(), fe.GetInputPort("cable_command"))
        builder.Connect(icmd.get_output_port(), fe.GetInputPort("insertion_command"))
        cable_in, ins_in = cmd.get_input_port(), icmd.get_input_port()
    t = ps.tracker
    tip0 = model.tip_position(model.rest_state(ins0))
    tracker = builder.AddNamedSystem("plant_tracker", TrackerModel(t.rate, t.latency, t.noise_rms,
                                                                   t.drop_probability, t.seed, tip0))
    builder.Connect(drives.GetOutputPort("cable_displacement"), fe.GetInputPort("cable_displacement"))
    builder.Connect(drives.GetOutputPort("insertion"), fe.GetInputPort("insertion"))
    builder.Connect(fe.GetOutputPort("true_tip_position"), tracker.GetInputPort("true_tip_position"))
    return PlantPorts(
        inputs={"cable_displacement": cable_in, "insertion": ins_in},
        outputs={"tip_position": tracker.GetOutputPort("tip_position"),
                 "tip_valid": tracker.GetOutputPort("tip_valid"),
                 "measured_cable_displacement": drives.GetOutputPort("cable_displacement"),
                 "measured_insertion": drives.GetOutputPort("insertion")},
        extras={"sim_tip_position": fe.GetOutputPort("true_tip_position"),
                "sim_shape": fe.GetOutputPort("shape"),
                "sim_contact_forces": fe.GetOutputPort("contact_forces"),
                "sim_step_failures": fe.GetOutputPort("step_failures")})
