# A node's answer to a ParamChange.
cardiotwin_msgs/Header header
uint64 request_id
string node
string name
bool accepted
string applies_at
string reason
