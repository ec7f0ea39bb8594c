//! Files of `assets/` embedded into the binary: robot descriptions and station configs.
//!
//! Everything a fresh install needs ships inside `geomvla`; users can still point commands at
//! their own files on disk.

/// URDF of the ALOHA2 follower arm, ViperX 300 S.
pub const VX300S_URDF: &str = include_str!("../urdf/vx300s.urdf");
/// URDF of the ALOHA2 leader arm, WidowX 250 S.
pub const WX250S_URDF: &str = include_str!("../urdf/wx250s.urdf");
/// The simulated single-arm ALOHA2 station of the paper's real-world rig.
pub const ALOHA2_SIM_STATION: &str = include_str!("../station/aloha2_sim.toml");
/// The paper's real single-arm ALOHA2 rig: its cameras' intrinsics, mounts and depth sensors
/// (values to measure per rig, as its comments say).
pub const ALOHA2_REAL_STATION: &str = include_str!("../station/aloha2_real.toml");

/// The Dynamixel rig of the right ALOHA2 arm pair (servo ids, shadows, modes, limits).
pub const ALOHA2_RIGHT_RIG: &str = include_str!("../rig/aloha2_right.toml");

/// `config.json` of the built-in policy: the `sim` preset trained on scripted stack_blocks
/// demonstrations (its `provenance` under `assets/policy/sim_stack_blocks/` says how).
pub const SIM_POLICY_CONFIG: &str = include_str!("../policy/sim_stack_blocks/config.json");
/// `model.safetensors` of the built-in policy.
pub const SIM_POLICY_WEIGHTS: &[u8] =
    include_bytes!("../policy/sim_stack_blocks/model.safetensors");

/// An embedded file by its name relative to `assets/` (for example `urdf/vx300s.urdf`).
pub fn embedded(name: &str) -> Option<&'static str> {
    EMBEDDED
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, text)| *text)
}

/// Every embedded file as `(name relative to assets/, contents)`.
pub const EMBEDDED: &[(&str, &str)] = &[
    ("urdf/vx300s.urdf", VX300S_URDF),
    ("urdf/wx250s.urdf", WX250S_URDF),
    ("station/aloha2_sim.toml", ALOHA2_SIM_STATION),
    ("station/aloha2_real.toml", ALOHA2_REAL_STATION),
    ("rig/aloha2_right.toml", ALOHA2_RIGHT_RIG),
];

#[cfg(test)]
mod tests {
    #[test]
    fn embedded_files_are_found_by_name() {
        assert!(
            super::embedded("urdf/vx300s.urdf")
                .unwrap()
                .contains("<robot name=\"vx300s\">")
        );
        assert!(super::embedded("missing.urdf").is_none());
    }
}
