# Activation and repolarisation times of one beat, computed during the run.
cardiotwin_msgs/Header header
uint32 beat
float32[] activation_ms      # first upstroke crossing; NaN where the cell did not activate
float32[] repolarisation_ms  # APD90-based; NaN where not repolarised
