"""Facts of the paper's set-up (Sec. VI), the single source of the services' defaults."""

#: The UAV flies in the plane z = 32 m (world frame, ENU).
FLIGHT_ALTITUDE_M = 32.0
#: Feature heights are uniform in [0, 15.5] m.
MAX_FEATURE_HEIGHT_M = 15.5
#: GPS noise covariance N_GPS = 7.5 I3 (m^2).
GPS_COV = 7.5
#: Velocity measurement noise covariance N_v = 0.5 I3 ((m/s)^2), per sample.
VELOCITY_COV = 0.5
