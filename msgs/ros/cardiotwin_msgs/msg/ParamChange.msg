# A request to change one parameter of one node.
cardiotwin_msgs/Header header
string target_node
string name
string value_json
uint64 request_id
