"""Station builder in the style of ``MakeHardwareStation(scenario, hardware=...)``
(RussTedrake/manipulation ``station.py``): the plant variant + the controller block (+ the
Meshcat visualiser), one Diagram with the same port names whichever plant it holds.

Station ports:

* input ``insertion_request`` (1, m): the operator's insertion (an insertion source or
  a teleoperation device connects here);
* outputs, shared by every variant: the plant's ``tip_position`` (3, m), ``tip_valid``
  (1), ``measured_cable_displacement`` (4, m), ``measured_insertion`` (1, m); the
  controller's ``cable_displacement`` (4, m command), ``insertion`` (1, m command),
  ``fe_shape``, ``contact_forces`` (estimated), ``tracking_error`` (3, m), plus
  ``projection``, ``fe_tip_position`` (3), ``fe_status`` (1), ``fe_solve_time`` (1, s);
* simulation only (the truth a real robot does not give): ``sim_tip_position`` (3, m),
  ``sim_shape``, ``sim_contact_forces`` (the "real" robot's contact forces),
  ``sim_step_failures`` (1).
"""
from __future__ import annotations

from pydrake.systems.framework import DiagramBuilder

from ..scenario import Scenario
from .controller import make_controller, warm_up
from .hardware import add_hardware_plant, hardware_devices
from .plant import add_simulated_plant
from .ports import PLANT_OUTPUTS, PlantPorts, export_plant_ports

__all__ = ["make_station", "add_plant", "make_plant", "STATION_OUTPUTS", "SIM_OUTPUTS"]

STATION_OUTPUTS = list(PLANT_OUTPUTS) + ["cable_displacement", "insertion", "fe_shape", "contact_forces",
                                         "tracking_error", "projection", "fe_tip_position", "fe_status",
                                         "fe_solve_time"]
SIM_OUTPUTS = ["sim_tip_position", "sim_shape", "sim_contact_forces", "sim_step_failures"]


def add_plant(builder: DiagramBuilder, scenario: Scenario, hardware: bool = False,
              initial_insertion: float | None = None) -> PlantPorts:
    """Add the simulated robot, or with ``hardware`` the hardware plant (Aurora tracker +
    CANopen drives), to ``builder``; ports keyed by the shared names."""
    ins0 = scenario.insertion.value(0.0) if initial_insertion is None else initial_insertion
    if hardware:
        return add_hardware_plant(builder, scenario, ins0)
    return add_simulated_plant(builder, scenario, ins0)


def make_plant(scenario: Scenario, hardware: bool = False):
    """A plant Diagram with exactly the shared plant ports (simulated, or hardware: issue 6)."""
    builder = DiagramBuilder()
    ports = add_plant(builder, scenario, hardware)
    export_plant_ports(builder, ports)
    d = builder.Build()
    d.set_name("hardware_plant" if hardware else "simulated_plant")
    return d


def make_station(scenario: Scenario, hardware: bool = False, meshcat=None, visualizer_rate: float = 20.0):
    """Build the station Diagram for ``scenario`` (see module doc for its ports).

    ``hardware=True`` puts the hardware plant (Aurora + drives, issue 6) in place of the
    simulated robot; ``meshcat`` (a ``pydrake.geometry.Meshcat``) adds the visualiser.
    """
    if hardware:
        hardware_devices(scenario)   # a missing or wrong device file is reported before any compilation
    builder = DiagramBuilder()
    ins0 = scenario.insertion.value(0.0)
    block = make_controller(scenario, initial_insertion=ins0)
    if hardware:                     # kernels loaded (or compiled) before the devices open and the clock runs
        warm_up(block, ins0)
    plant = add_plant(builder, scenario, hardware, ins0)
    ctrl = builder.AddNamedSystem("controller", block)
    for name in ("cable_displacement", "insertion"):
        builder.Connect(ctrl.GetOutputPort(name), plant.inputs[name])
    for name in ("tip_position", "tip_valid"):
        builder.Connect(plant.outputs[name], ctrl.GetInputPort(name))
    builder.ExportInput(ctrl.GetInputPort("insertion_request"), "insertion_request")
    for name in PLANT_OUTPUTS:
        builder.ExportOutput(plant.outputs[name], name)
    for name in STATION_OUTPUTS[len(PLANT_OUTPUTS):]:
        builder.ExportOutput(ctrl.GetOutputPort(name), name)
    for name, port in plant.extras.items():
        builder.ExportOutput(port, name)
    if meshcat is not None:
        from .visualizer import CatheterVisualizer
        env = scenario.load_environment()
        vis = builder.AddNamedSystem("visualizer", CatheterVisualizer(
            meshcat, env, scenario.build_trajectory(env), rate=visualizer_rate,
            with_plant_shape="sim_shape" in plant.extras))
        builder.Connect(ctrl.GetOutputPort("fe_shape"), vis.GetInputPort("fe_shape"))
        builder.Connect(ctrl.GetOutputPort("contact_forces"), vis.GetInputPort("contact_forces"))
        builder.Connect(ctrl.GetOutputPort("projection"), vis.GetInputPort("projection"))
        builder.Connect(plant.outputs["tip_position"], vis.GetInputPort("tip_position"))
        builder.Connect(plant.outputs["tip_valid"], vis.GetInputPort("tip_valid"))
        if "sim_shape" in plant.extras:
            builder.Connect(plant.extras["sim_shape"], vis.GetInputPort("plant_shape"))
    d = builder.Build()
    d.set_name("hardware_station" if hardware else "simulated_station")
    return d
