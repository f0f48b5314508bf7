# Every electrode set of the session; one Vm field serves all of them.
cardiotwin_msgs/Header header
string[] electrode_names     # RA, LA, LL, RL, V1..V6
cardiotwin_msgs/ElectrodeSet[] sets
