# What the delineator found in one lead; NaN means "not found", never an invented value.
string lead
float64 qrs_onset_ms
float64 qrs_offset_ms
float64 qrs_duration_ms
float64 t_peak_ms
float64 t_end_ms
float64 tpte_ms
float64 qt_ms
float64 st_mv
float64 t_amplitude_mv
string[] flags
