# One placement of the ten electrodes relative to the heart (baseline or a transform).
uint32 id                    # 0 baseline, 1..42 the study's transforms
string name                  # e.g. "baseline", "tz+10mm", "spin-5deg"
float64[3] translation_mm    # heart translation relative to the torso
float64 spin_deg
float64 verticality_deg
float64 tilt_deg
float64[] positions_mm       # 3 per electrode in ElectrodeSets.electrode_names order, heart frame
