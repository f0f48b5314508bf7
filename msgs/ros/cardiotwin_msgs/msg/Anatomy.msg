# The heart the solver runs on: a voxel mesh of the myocardium with its per-cell fields.
cardiotwin_msgs/Header header
string subject_id
string sex                   # "F", "M" or "" when unknown
float64 age_years            # NaN when unknown
float64 spacing_mm
float64[3] origin_mm         # centre of grid voxel (0, 0, 0); frame x left, y posterior, z superior
uint32[3] dims
float64 myocardial_volume_ml
float64[3] centre_mm         # heart centre, the origin of electrode transforms
float64[3] orientation_deg   # spin, verticality, tilt of the long axis in the torso
float64[] electrodes_mm      # the subject's own ten electrodes (RA, LA, LL, RL, V1..V6), 3 each; empty if none
uint32[] ijk                 # 3 per cell: grid index
float32[] fibre              # 3 per cell, unit
float32[] sheet              # 3 per cell, unit
float32[] normal             # 3 per cell, unit
uint8[] cell_type            # 0 endo, 1 mid, 2 epi
uint8[] zone                 # 0 healthy, 1 border zone, 2 infarct core
float32[] conductivity_multiplier
float32[] iks_scale
float32[] uvc                # 4 per cell (Cobiveco): tm, ab, rt, tv; empty when not computed
uint32[] stimulus_cells      # early activation sites
float32[] stimulus_times_ms  # one per stimulus cell, within the beat
uint8[] stimulus_from_schedule  # one per stimulus cell: 1 stimulated by the endocardial schedule, 0 a root site
