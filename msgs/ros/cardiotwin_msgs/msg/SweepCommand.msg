# Starts, cancels or hands out work of a sweep.
cardiotwin_msgs/Header header
string sweep_id
string action                # "start", "cancel", "job"
string spec_json
