# Liveness and progress of one node.
cardiotwin_msgs/Header header
string node
string kind
string host
uint32 pid
string state                 # "starting", "running", "done", "failed", "stopping"
float64 progress             # 0..1, NaN when unknown
uint32 beats_done
float64 sim_time_ms
float64 cell_steps_per_s
float64 eta_s                # NaN when unknown
string message
