"""The port names every plant and controller variant agrees on (DESIGN.md section 5), and
the Python value types carried by the abstract ports.

SI units, world frame. A plant (simulated robot, or hardware: tracker + drives) has
exactly :data:`PLANT_INPUTS` and :data:`PLANT_OUTPUTS`; the controller block has
:data:`CONTROLLER_INPUTS` and :data:`CONTROLLER_OUTPUTS`. Vector ports carry their size,
abstract ports ``None``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["PLANT_INPUTS", "PLANT_OUTPUTS", "CONTROLLER_INPUTS", "CONTROLLER_OUTPUTS", "N_CABLES",
           "ContactSet", "Shape", "PlantPorts", "export_plant_ports", "port_names", "check_ports"]

N_CABLES = 4

PLANT_INPUTS: dict[str, int | None] = {"cable_displacement": N_CABLES, "insertion": 1}
PLANT_OUTPUTS: dict[str, int | None] = {"tip_position": 3, "tip_valid": 1,
                                        "measured_cable_displacement": N_CABLES, "measured_insertion": 1}
CONTROLLER_INPUTS: dict[str, int | None] = {"insertion_request": 1, "tip_position": 3, "tip_valid": 1}
CONTROLLER_OUTPUTS: dict[str, int | None] = {"cable_displacement": N_CABLES, "insertion": 1, "fe_shape": None,
                                             "contact_forces": None, "tracking_error": 3}


@dataclass
class ContactSet:
    """Contact forces on the catheter (world frame): points (c,3) m on the catheter axis,
    unit normals (c,3) = direction of the force on the catheter, magnitudes (c,) N of its
    normal part; ``friction`` (c,3) N its tangential (Coulomb) part, or (0,3) when the
    environment is frictionless (the force at contact i is then normals[i] magnitudes[i])."""

    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    magnitudes: np.ndarray = field(default_factory=lambda: np.zeros(0))
    friction: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def friction_forces(self) -> np.ndarray:
        """(c,3) N tangential parts (zeros when none were given)."""
        return self.friction if len(self.friction) == self.count else np.zeros((self.count, 3))

    @property
    def forces(self) -> np.ndarray:
        return self.normals * self.magnitudes[:, None]

    @property
    def count(self) -> int:
        return int(self.magnitudes.size)


@dataclass
class Shape:
    """A catheter configuration: node positions (N,3) m and frames (N,3,3) (first column
    the catheter axis), world frame; tip (3,) m."""

    p: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    R: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    tip: np.ndarray = field(default_factory=lambda: np.zeros(3))


def port_names(system) -> tuple[list[str], list[str]]:
    """(input names, output names) of a Drake System, in declaration order."""
    ins = [system.get_input_port(i).get_name() for i in range(system.num_input_ports())]
    outs = [system.get_output_port(i).get_name() for i in range(system.num_output_ports())]
    return ins, outs


def check_ports(system, inputs: dict, outputs: dict, what: str) -> None:
    """Raise ValueError unless ``system`` has exactly these ports with these sizes."""
    ins, outs = port_names(system)
    if ins != list(inputs) or outs != list(outputs):
        raise ValueError(f"{what}: ports {ins} -> {outs}, expected {list(inputs)} -> {list(outputs)}")
    for names, get in ((inputs, system.GetInputPort), (outputs, system.GetOutputPort)):
        for name, size in names.items():
            port = get(name)
            if size is not None and port.size() != size:
                raise ValueError(f"{what}: port {name!r} has size {port.size()}, expected {size}")


@dataclass
class PlantPorts:
    """The ports of a plant variant wired into a builder, by the shared names, plus
    variant-only extras (simulation truth: ``sim_tip_position``, ``sim_shape``,
    ``sim_contact_forces``, ``sim_step_failures``)."""

    inputs: dict
    outputs: dict
    extras: dict = field(default_factory=dict)


def export_plant_ports(builder, ports: PlantPorts) -> None:
    """Export a plant's shared ports (and only those), in the shared order."""
    if list(ports.inputs) != list(PLANT_INPUTS) or list(ports.outputs) != list(PLANT_OUTPUTS):
        raise ValueError(f"plant ports {list(ports.inputs)} -> {list(ports.outputs)} differ from the shared "
                         f"declaration {list(PLANT_INPUTS)} -> {list(PLANT_OUTPUTS)}")
    for name, port in ports.inputs.items():
        builder.ExportInput(port, name)
    for name, port in ports.outputs.items():
        builder.ExportOutput(port, name)
