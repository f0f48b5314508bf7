# One parameter a node declares: its type, unit, range and when a change takes effect.
string name
string type                  # "f64", "i64", "bool", "string"
string value_json            # current value, JSON
string unit
float64 min                  # NaN when unbounded
float64 max                  # NaN when unbounded
string applies_at            # "next_step", "next_beat", "restart"
string description
