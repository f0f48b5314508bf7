# The parameters of one node (latched).
cardiotwin_msgs/Header header
string node
cardiotwin_msgs/ParamDecl[] params
