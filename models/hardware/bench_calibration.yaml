rotation:
- - 0.0
  - -1.0
  - 0.0
- - -1.0
  - -0.0
  - -0.0
- - 0.0
  - 0.0
  - -1.0
translation_m:
- 0.05
- -0.02
- -0.2
rms_residual_m: 0.0
n_pairs: 0
