"""RawNeRF training in JAX: fast fields, the raw loss, exposure calibration."""
