# The clinical reading of one beat for one electrode set, with the thresholds that decided it.
cardiotwin_msgs/Header header
uint32 electrode_set_id
uint32 beat
string sex
float64 age_years
string guideline
cardiotwin_msgs/LeadMeasurement[] leads
bool st_elevation
string[] elevated_leads
string[] contiguous_pairs    # e.g. "V2-V3"
float64[] thresholds_mv      # one per entry of leads
bool st_depression
bool qrs_prolonged
float64 max_qrs_duration_ms
bool tpte_prolonged
string[] flags
