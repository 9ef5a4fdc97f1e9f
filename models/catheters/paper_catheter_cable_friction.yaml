# The paper catheter (paper_catheter.yaml) with tendon-sheath friction mu_c = 0.1 on each
# cable (capstan law with a stick band, fem/cables.py): a robot whose tendons rub in their
# lumens. Used as the simulated robot (plant.catheter) of the cable-friction scenarios.
# friction_play 20 um: a tendon of EA ~ 3e3 N and 0.2 m stretches that much across a stick band
# of ~0.3 N, so a drive reversal shorter than that leaves the guides stuck.
#
# A cable-driven catheter like the one of Zhang et al. (RA-L 2019, Fig. 4c): 7 mm outer
# diameter, four cables at 90 degrees, a soft bending section on a stiffer shaft.
#
# Stiffness of the bending section, chosen so that about 1 N of cable tension bends it by
# about 90 degrees: a straight tip-terminated cable at offset r gives curvature
# kappa = T r / EI, so the bend angle is theta = T r L_b / EI. With T = 1 N, r = 2.5 mm,
# L_b = 50 mm and theta = pi/2: EI = 1 * 0.0025 * 0.05 / (pi/2) = 7.96e-5 N m^2.
# The section (OD 7 mm, ID 3 mm) has I = pi/64 (7^4 - 3^4) mm^4 = 113.9 mm^4, hence
# E = 7.96e-5 / 1.139e-10 = 0.70 MPa (an effective modulus, as for a notched or braided
# polymer bending section). Axial compression under 1 N shortens it by T/EA = 4.5 %, so
# the bend is about 86 degrees.
# The shaft is 30 times stiffer (E = 21 MPa): it follows the tube under contact forces
# of a few tenths of a newton and barely bends under the cable tensions.
name: paper_catheter_cable_friction
description: The paper catheter with tendon-sheath friction mu_c = 0.1 on every cable (issue 15).
nodes: 101
segments:
  - name: shaft
    length: 0.150
    outer_diameter: 0.007
    inner_diameter: 0.003
    youngs_modulus: 2.1e7
    poisson_ratio: 0.45
    density: 1100.0
  - name: bending_section
    length: 0.050
    outer_diameter: 0.007
    inner_diameter: 0.003
    youngs_modulus: 7.0e5
    poisson_ratio: 0.45
    density: 1100.0
cables:           # angle in rad from the local y axis towards local z
  - {name: cable_1, offset_radius: 0.0025, angle: 0.0,       max_tension: 3.0, friction: 0.1, friction_play: 2.0e-5}
  - {name: cable_2, offset_radius: 0.0025, angle: 1.5707963, max_tension: 3.0, friction: 0.1, friction_play: 2.0e-5}
  - {name: cable_3, offset_radius: 0.0025, angle: 3.1415927, max_tension: 3.0, friction: 0.1, friction_play: 2.0e-5}
  - {name: cable_4, offset_radius: 0.0025, angle: 4.7123890, max_tension: 3.0, friction: 0.1, friction_play: 2.0e-5}
tip_offset: 0.0
gravity: null
contact_samples_per_element: 3   # contact points along each 2 mm element (fixed material points)
contact_margin: 3.0e-4           # m: candidates within 0.3 mm of a wall (a step moves far less)
insertion_axis: [1.0, 0.0, 0.0]
# At insertion 0 the tip is 5 mm inside the tube, whose entrance is the world origin.
base_position: [-0.195, 0.0, 0.0]
