//! Files of `assets/` embedded into the binary: robot descriptions and station configs.
