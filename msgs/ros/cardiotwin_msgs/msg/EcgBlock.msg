# A block of twelve-lead ECG samples for every electrode set.
cardiotwin_msgs/Header header
float64 sample_rate_hz
float64 t0_ms                # sim time of the first sample
uint32 n_samples
string unit                  # "mV"
string scale                 # how amplitudes were made: "physical" (torso sigma_b) or "paper-0.0392"
float64 scale_factor         # sigma_b in S/m for "physical", the empirical factor otherwise
string[] leads               # I, II, III, aVR, aVL, aVF, V1..V6
uint32[] electrode_set_ids
bool final_block             # the last block of this run
float32[] samples            # [set][lead][sample]
