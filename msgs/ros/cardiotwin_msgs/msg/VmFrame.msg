# Transmembrane potential of every mesh cell at one instant. On iceoryx2 the array is a
# shared-memory slice read in place.
cardiotwin_msgs/Header header
uint32 beat
bool final_frame             # the solver's last frame of this run
float32[] vm_mv              # one per cell, in Anatomy cell order
