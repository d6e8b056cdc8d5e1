"""The hand-held probe and its active vibration absorber: models, tuning, stability,
operational ranges and time-domain simulation."""
