"""The controller block (one Diagram, used unchanged by every plant variant).

* :class:`FELoopSystem` wraps :class:`catheter_drake.control.fe_loop.FEControlLoop`: the
  controller-side FE model driven along the trajectory by the FEM controller, one step
  per period (``fe_loop.rate``). Discrete state: the FE beam state with its tangent hints,
  the loop memory (last tensions, last arc length of P), and the last step's outputs
  (J_a, cable displacements, contacts) so that every output is a pure function of the
  Context. Constant data (the model, the trajectory) live on the System.
* :class:`RobotControllerSystem` wraps :class:`catheter_drake.control.robot_controller.RobotController`
  and its own :class:`~catheter_drake.control.projection.Projection` of the measured tip, at the
  tracker's rate (``plant.tracker.rate``). Its memory (command, e_{k-1}, arc length of P,
  feed-forward correction) is discrete state; the RobotController object on the System is
  only a calculator reloaded from the Context each update.

  Feed-forward (``robot_loop.feedforward``): the command is the FE model's own cable
  displacement (what puts the model's tip on the trajectory) plus a correction c that the
  PD law (21)-(23) integrates, so the PD only has to remove the model mismatch instead of
  producing the whole bend. Without it, the paper's incremental PD; with
  ``robot_loop.pretension`` each pair of opposite cables is kept at the FE model's
  shortening (``fe_cable_displacement``, minus ``slack_margin``; robot_controller.py).
  ``robot_loop.backlash_play`` (m, 0: off) adds the dead-band inverse
  (``backlash_inverse``) to the command; the law integrates the uncompensated command.
  ``robot_loop.drive_step`` (m per update, 0: off) limits each update's command change,
  pretension included (RobotController ``drive_step``; not with feed-forward).

:func:`make_controller` builds the Diagram with ports :data:`~.ports.CONTROLLER_INPUTS` ->
:data:`~.ports.CONTROLLER_OUTPUTS` plus ``projection`` (abstract
:class:`~catheter_drake.control.projection.ProjectionFrame` of the measured tip),
``fe_tip_position`` (3) and ``fe_status`` (1: failed FE steps so far).

Units: SI, world frame; ``tracking_error`` = measured tip - P (3, m, world): P is the
nearest trajectory point, so this vector lies in the bending plane (its norm is the
paper's tracking error).
"""
from __future__ import annotations

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import PassThrough

from ..geometry.centreline import Centreline
from ..control.fe_loop import FEControlLoop, LoopMemory
from ..fem.model import FEModel
from ..control.projection import Projection, ProjectionFrame
from ..control.robot_controller import RobotController, backlash_inverse, jacobian_from_compliance
from ..scenario import Scenario
from .codec import BeamCodec
from .ports import CONTROLLER_INPUTS, ContactSet, Shape

__all__ = ["FELoopSystem", "RobotControllerSystem", "make_controller", "controller_model", "warm_up"]


def controller_model(scenario: Scenario) -> FEModel:
    """The controller's FE model: the nominal catheter in the environment."""
    return FEModel.from_spec(scenario.catheter_spec(), scenario.load_environment())


class FELoopSystem(LeafSystem):
    """FE model + FEM controller + projection (the FE loop of Fig. 2).

    Input ``insertion`` (1, m). Outputs ``fe_shape`` (:class:`Shape`), ``contact_forces``
    (:class:`ContactSet`, estimated), ``J_a`` (3 x a, row-major, world, m/m),
    ``fe_cable_displacement`` (a, m), ``fe_tip_position`` (3, m), ``fe_status`` (1: failed
    steps so far), ``solve_time`` (1, s: wall time of the last step).
    """

    def __init__(self, loop: FEControlLoop, period: float, max_contacts: int = 32, initial_insertion: float = 0.0):
        super().__init__()
        self.loop = loop
        m = loop.model
        self.model = m
        self.a = m.n_cables
        self.codec = BeamCodec(m, max_contacts)
        self.period = float(period)
        c = self.codec.size
        # extra layout after the codec: memory s (1), memory unreached (1), W_ea (3a), W_aa
        # (a * a), d_a (a), failures (1), solve time (1). J_a = W_ea W_aa^-1 is computed when
        # the output is evaluated (the robot loop's rate), not at every FE step.
        self.o_s, self.o_u, self.o_J = c, c + 1, c + 2
        self.o_Waa = self.o_J + 3 * self.a
        self.o_d = self.o_Waa + self.a * self.a
        self.o_f = self.o_d + self.a
        self.o_t = self.o_f + 1
        v0 = np.zeros(self.o_t + 1)
        s0 = m.rest_state(initial_insertion)
        self.codec.pack_state(v0, s0)
        mem = loop.initial_memory(s0)
        v0[self.o_s] = np.nan if mem.s is None else mem.s
        # the compliances at the initial state: the robot loop has a Jacobian before the first FE step
        from ..fem.model import Inputs
        cs0 = m.constraint_space(s0, Inputs(insertion=initial_insertion))
        v0[self.o_J:self.o_Waa] = cs0.W_ea.ravel()
        v0[self.o_Waa:self.o_d] = cs0.W_aa.ravel()
        v0[self.o_d:self.o_f] = m.cable_displacements(s0)
        self._ins = self.DeclareVectorInputPort("insertion", 1)
        self._xi = self.DeclareDiscreteState(v0)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        xd = {self.xd_ticket()}
        self.DeclareAbstractOutputPort("fe_shape", lambda: Value(Shape()), self._calc_shape, xd)
        self.DeclareAbstractOutputPort("contact_forces", lambda: Value(ContactSet()), self._calc_contacts, xd)
        self.DeclareVectorOutputPort("J_a", 3 * self.a, self._calc_J, xd)
        self.DeclareVectorOutputPort("fe_cable_displacement", self.a,
                                     lambda c_, o: o.SetFromVector(self._v(c_)[self.o_d:self.o_f]), xd)
        self.DeclareVectorOutputPort("fe_tip_position", 3, self._calc_tip, xd)
        self.DeclareVectorOutputPort("fe_status", 1, lambda c_, o: o.SetFromVector(self._v(c_)[self.o_f:self.o_t]), xd)
        self.DeclareVectorOutputPort("solve_time", 1, lambda c_, o: o.SetFromVector(self._v(c_)[self.o_t:]), xd)

    def _v(self, context):
        return context.get_discrete_state(self._xi).get_value()

    def _update(self, context, discrete_state):
        v = self._v(context)
        s = self.codec.state(v)
        mem = LoopMemory(np.zeros(self.a) if s.lam_a is None else np.array(s.lam_a, float),
                         None if np.isnan(v[self.o_s]) else float(v[self.o_s]), int(v[self.o_u]))
        ins = float(self._ins.Eval(context)[0])
        out = discrete_state.get_mutable_vector(self._xi).get_mutable_value()
        try:
            r = self.loop.step(s, ins, mem)
            ok = r.ok and bool(np.all(np.isfinite(r.state.p)))
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            # (ArithmeticError: a non-finite update or a degenerate cable path, FloatingPointError)
            ok, r = False, None
        if not ok:
            out[self.o_f] = v[self.o_f] + 1
            if r is None:
                return EventStatus.Succeeded()
        st = r.state
        st.lam_a = np.asarray(r.memory.lam_a, float)  # the memory's tensions are the loop's warm start
        self.codec.pack_state(out, st)
        self.codec.pack_contacts(out, r.contact_points, r.contact_normals, r.lam_c, r.contact_friction)
        out[self.o_s] = np.nan if r.memory.s is None else r.memory.s
        out[self.o_u] = r.memory.unreached
        out[self.o_J:self.o_Waa] = r.W_ea.ravel()
        out[self.o_Waa:self.o_d] = r.W_aa.ravel()
        out[self.o_d:self.o_f] = r.cable_displacement
        out[self.o_t] = r.solve_time_s
        return EventStatus.Succeeded()

    def _calc_J(self, context, output):
        v = self._v(context)
        a = self.a
        output.SetFromVector(jacobian_from_compliance(v[self.o_J:self.o_Waa].reshape(3, a),
                                                      v[self.o_Waa:self.o_d].reshape(a, a)).ravel())

    def _calc_shape(self, context, output):
        s = self.codec.state(self._v(context))
        output.set_value(Shape(s.p, s.R, self.model.tip_position(s)))

    def _calc_contacts(self, context, output):
        output.set_value(self.codec.contacts(self._v(context)))

    def _calc_tip(self, context, output):
        output.SetFromVector(self.model.tip_position(self.codec.state(self._v(context))))


class RobotControllerSystem(LeafSystem):
    """PD robot controller (eqs. 21-23) with its projection, at the tracker's rate.

    Inputs ``tip_position`` (3, m), ``tip_valid`` (1), ``J_a`` (3a, row-major world),
    ``fe_cable_displacement`` (a, m). Outputs ``cable_displacement`` (a, m command),
    ``tracking_error`` (3, m: measured tip - P, world), ``projection`` (ProjectionFrame).
    """

    def __init__(self, projection: Projection, period: float, n_a: int = 4, K_P: float = 0.2, K_D: float = 0.002,
                 mode: str = "decoupled", feedforward: bool = False, start_time: float = 0.0, target=None,
                 max_step: float = 1e-3, d_min: float = -0.01, d_max: float = 0.01,
                 pairs=None, slack_margin: float | None = None, backlash_play: float = 0.0,
                 drive_step: float = 0.0):
        super().__init__()
        if not (np.isfinite(backlash_play) and backlash_play >= 0):
            raise ValueError(f"backlash_play must be a finite value >= 0 (m), got {backlash_play!r}")
        self.play = float(backlash_play)
        self.projection = projection
        self.period = float(period)
        self.a = int(n_a)
        self.feedforward = bool(feedforward)
        self.start_time = float(start_time)
        self.target = None if (target is None or mode != "coupled") else np.asarray(target, float)
        self.d_min, self.d_max = float(d_min), float(d_max)
        lim = 1.0 if feedforward else None  # the correction is limited by the total range below
        self.rc = RobotController(self.a, K_P, K_D, d_min=-lim if lim else d_min, d_max=lim if lim else d_max,
                                  max_step=max_step, mode=mode,
                                  pairs=None if feedforward else pairs,
                                  slack_margin=None if (feedforward or pairs is None) else slack_margin,
                                  drive_step=None if (feedforward or not drive_step) else drive_step)
        self._tip = self.DeclareVectorInputPort("tip_position", 3)
        self._valid = self.DeclareVectorInputPort("tip_valid", 1)
        self._J = self.DeclareVectorInputPort("J_a", 3 * self.a)
        self._dfe = self.DeclareVectorInputPort("fe_cable_displacement", self.a)
        ne = 3 if mode == "coupled" else 2
        self.ne = ne
        # state: command (a), correction (a), e_prev (ne), has_prev (1), s (1, nan=None), error3 (3), P (3), frame (9)
        a = self.a
        self.o_cmd, self.o_c, self.o_e = 0, a, 2 * a
        self.o_h = self.o_e + ne
        self.o_s = self.o_h + 1
        self.o_err = self.o_s + 1
        self.o_P = self.o_err + 3
        self.o_F = self.o_P + 3
        # backlash compensation: uncompensated command (a), direction of its last motion (a)
        self.o_law = self.o_F + 9
        self.o_dir = self.o_law + a
        x0 = np.zeros(self.o_dir + a)
        x0[self.o_s] = np.nan
        x0[self.o_F:self.o_law] = np.eye(3).ravel()
        self._x = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        xd = {self.xd_ticket()}
        self.DeclareVectorOutputPort("cable_displacement", a, lambda c, o: o.SetFromVector(self._xv(c)[:a]), xd)
        self.DeclareVectorOutputPort("tracking_error", 3,
                                     lambda c, o: o.SetFromVector(self._xv(c)[self.o_err:self.o_P]), xd)
        self.DeclareAbstractOutputPort("projection", lambda: Value(ProjectionFrame(0.0, np.zeros(3), np.eye(3),
                                                                                   np.zeros(3), np.zeros(2))),
                                       self._calc_projection, xd)

    def _xv(self, context):
        return context.get_discrete_state(self._x).get_value()

    def _calc_projection(self, context, output):
        x = self._xv(context)
        e3 = x[self.o_err:self.o_P].copy()
        F = x[self.o_F:self.o_law].reshape(3, 3).copy()
        s = 0.0 if np.isnan(x[self.o_s]) else float(x[self.o_s])
        output.set_value(ProjectionFrame(s, x[self.o_P:self.o_F].copy(), F, e3, F[:, 1:3].T @ e3))

    def _update(self, context, discrete_state):
        x = np.array(self._xv(context))
        if context.get_time() < self.start_time - 1e-12:
            return EventStatus.Succeeded()   # controller not started: hold zero cables
        if float(self._valid.Eval(context)[0]) < 0.5:
            return EventStatus.Succeeded()   # dropped frame: hold the command and e_{k-1}
        tip = np.asarray(self._tip.Eval(context), float)
        if not np.all(np.isfinite(tip)):
            return EventStatus.Succeeded()
        a = self.a
        s_hint = None if np.isnan(x[self.o_s]) else float(x[self.o_s])
        pf = self.projection.project(tip, s_hint)
        J = np.asarray(self._J.Eval(context), float).reshape(3, a)
        rc = self.rc
        law = x[self.o_law:self.o_dir] if self.play > 0 else x[:a]
        rc.cable_displacement = x[self.o_c:self.o_e].copy() if self.feedforward else law.copy()
        rc.e_prev = x[self.o_e:self.o_h].copy() if x[self.o_h] > 0.5 else None
        taut = np.asarray(self._dfe.Eval(context), float) if rc.pairs is not None else None
        new = rc.update(tip, pf.P, pf.frame, J, True, self.target, taut)
        if self.feedforward:
            x[self.o_c:self.o_e] = new
            x[:a] = np.clip(np.asarray(self._dfe.Eval(context), float) + new, self.d_min, self.d_max)
        else:
            x[:a] = new
        if self.play > 0:   # dead-band inverse on the command (backlash_inverse)
            cmd, x[self.o_dir:] = backlash_inverse(x[:a], x[self.o_law:self.o_dir], x[self.o_dir:], self.play)
            x[self.o_law:self.o_dir] = x[:a]
            x[:a] = np.clip(cmd, self.d_min, self.d_max)
        x[self.o_e:self.o_h] = rc.e_prev
        x[self.o_h] = 1.0
        x[self.o_s] = pf.s
        x[self.o_err:self.o_P] = pf.error_3d
        x[self.o_P:self.o_F] = pf.P
        x[self.o_F:self.o_law] = pf.frame.ravel()
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)
        return EventStatus.Succeeded()


def opposite_cables(model: FEModel) -> list[tuple[int, int]]:
    """Pairs of cables (i, j) of ``model`` on opposite sides of the axis (offsets within
    1 degree of antiparallel, the same routing), for the robot loop's pretension."""
    c = model.cables
    off = c.offsets[:, 1:] / np.linalg.norm(c.offsets[:, 1:], axis=1, keepdims=True)
    pairs, used = [], set()
    for i in range(c.count):
        for j in range(i + 1, c.count):
            if i in used or j in used:
                continue
            same = c.routes[i][0] == c.routes[j][0] and c.routes[i][-1] == c.routes[j][-1]
            if same and float(off[i] @ off[j]) < -np.cos(np.radians(1.0)):
                pairs.append((i, j))
                used |= {i, j}
    return pairs


def make_controller(scenario: Scenario, trajectory: Centreline | None = None, model: FEModel | None = None,
                    initial_insertion: float | None = None):
    """The controller block Diagram for ``scenario`` (ports: see module doc)."""
    model = controller_model(scenario) if model is None else model
    if trajectory is None:
        trajectory = scenario.build_trajectory(model.environment)
    ins0 = scenario.insertion.value(0.0) if initial_insertion is None else initial_insertion
    fl, rl = scenario.fe_loop, scenario.robot_loop
    loop = FEControlLoop(model, trajectory, method=fl.method, window=scenario.trajectory.window,
                         effort_weight=fl.effort_weight, max_tip_step=fl.max_tip_step, friction=fl.friction)
    builder = DiagramBuilder()
    gate = builder.AddNamedSystem("insertion_gate", PassThrough(1))
    fe = builder.AddNamedSystem("fe_loop", FELoopSystem(loop, 1.0 / fl.rate, fl.max_contacts, ins0))
    rc = builder.AddNamedSystem("robot_controller", RobotControllerSystem(
        Projection(trajectory, scenario.trajectory.window), 1.0 / scenario.plant.tracker.rate, model.n_cables,
        rl.K_P, rl.K_D, rl.mode, rl.feedforward, rl.start_time, rl.target, rl.max_step, rl.d_min, rl.d_max,
        *((opposite_cables(model), rl.slack_margin) if rl.pretension else (None, None)),
        backlash_play=rl.backlash_play, drive_step=rl.drive_step))
    builder.Connect(gate.get_output_port(), fe.GetInputPort("insertion"))
    builder.Connect(fe.GetOutputPort("J_a"), rc.GetInputPort("J_a"))
    builder.Connect(fe.GetOutputPort("fe_cable_displacement"), rc.GetInputPort("fe_cable_displacement"))
    builder.ExportInput(gate.get_input_port(), "insertion_request")
    builder.ExportInput(rc.GetInputPort("tip_position"), "tip_position")
    builder.ExportInput(rc.GetInputPort("tip_valid"), "tip_valid")
    builder.ExportOutput(rc.GetOutputPort("cable_displacement"), "cable_displacement")
    builder.ExportOutput(gate.get_output_port(), "insertion")
    builder.ExportOutput(fe.GetOutputPort("fe_shape"), "fe_shape")
    builder.ExportOutput(fe.GetOutputPort("contact_forces"), "contact_forces")
    builder.ExportOutput(rc.GetOutputPort("tracking_error"), "tracking_error")
    builder.ExportOutput(rc.GetOutputPort("projection"), "projection")
    builder.ExportOutput(fe.GetOutputPort("fe_tip_position"), "fe_tip_position")
    builder.ExportOutput(fe.GetOutputPort("fe_status"), "fe_status")
    builder.ExportOutput(fe.GetOutputPort("solve_time"), "fe_solve_time")
    d = builder.Build()
    d.set_name("controller")
    assert list(CONTROLLER_INPUTS) == [d.get_input_port(i).get_name() for i in range(d.num_input_ports())]
    return d


def warm_up(controller, insertion: float) -> None:
    """Warm a controller block (:func:`make_controller`) up before a real-time run: its FE
    loop's kernels loaded now, not during the first steps
    (:meth:`~catheter_drake.control.fe_loop.FEControlLoop.warm_up`)."""
    controller.GetSubsystemByName("fe_loop").loop.warm_up(insertion)
