"""Solvers and controllers over the constraint space: the contact LCP (:mod:`.lcp`), the
mode QPs (:mod:`.mode_qp`) and the inverse problem (:mod:`.fem_controller`), the projection
of Algorithm 1 (:mod:`.projection`), the PD robot controller (:mod:`.robot_controller`)
and the FE model loop that ties them together (:mod:`.fe_loop`)."""
