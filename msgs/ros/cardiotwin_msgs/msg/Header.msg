# Common header of every cardiotwin message.
string schema        # "cardiotwin_msgs/msg/<Type>@<version>": decoders refuse a foreign payload
string session       # launch session id: messages of two sessions never mix
uint64 sequence      # per publisher, from 0
float64 sim_time_ms  # simulated time the message refers to
int64 wall_time_ns   # Unix time when it was published
string source_node   # name of the publishing node
