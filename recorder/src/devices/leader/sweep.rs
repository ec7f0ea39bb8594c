//! The calibration sweep as a leader: the follower visits a fixed set of arm poses, holding
//! still at each, and comes back to where it started. It gives `geomvla calib refine` what a
//! wrist camera's `T_ee_cam` needs: the table seen from tilts and turns about three different
//! axes, which pins every direction of the mount down (from one pose, depth cannot tell a slide
//! along the table from none). It needs no simulated world, so it drives the real follower
//! as well, through the same joint limits and per-tick step clamp as any leader.

use super::{Leader, LeaderError, LeaderInput, LeaderOutput};
use crate::station::GripperCalibration;
use crate::station::arm::{ARM_JOINTS, JOINTS, JointState};

/// The sweep's arm poses (follower joints, radians): from ALOHA's start pose, the wrist camera
/// looks straight down, then obliquely ahead, rolled right and left, turned to either side at
/// the waist, and rolled at the forearm over the table's middle. The table's normal, in the
/// camera's frame, points along directions up to 50° apart, and every view sees only table
/// (22–40 cm away on average, inside the D405's 7 cm–1 m).
pub const SWEEP_POSES: [[f64; ARM_JOINTS]; 8] = [
    [0.0, -0.96, 1.16, 0.0, 0.9, 0.0],
    [0.0, -0.96, 1.16, 0.0, 0.1, 0.0],
    [0.0, -0.96, 1.16, 0.0, 0.3, 0.9],
    [0.0, -0.96, 1.16, 0.0, 0.3, -0.9],
    [0.8, -0.7, 1.0, 0.0, 0.5, 0.6],
    [-0.8, -0.7, 1.0, 0.0, 0.5, -0.6],
    [0.0, -0.5, 0.8, 0.5, 0.8, 0.0],
    [0.0, -0.5, 0.8, -0.5, 0.8, 0.0],
];

/// Peak joint speed of the sweep's moves, rad/s.
pub const SWEEP_SPEED: f64 = 0.6;
/// Time held still at each pose, s (frames there are sharp and in step with the joints).
pub const SWEEP_DWELL_S: f64 = 0.6;

/// One leg of the sweep: from `from` to `to` in `move_s` (a cosine ease), then held `dwell_s`.
#[derive(Clone, Copy, Debug)]
struct Leg {
    from: [f64; ARM_JOINTS],
    to: [f64; ARM_JOINTS],
    move_s: f64,
    dwell_s: f64,
}

impl Leg {
    fn new(from: [f64; ARM_JOINTS], to: [f64; ARM_JOINTS], dwell_s: f64) -> Self {
        let widest = from
            .iter()
            .zip(&to)
            .map(|(a, b)| (b - a).abs())
            .fold(0.0, f64::max);
        // A cosine ease peaks at π/2 times its mean speed.
        let move_s = (widest * std::f64::consts::FRAC_PI_2 / SWEEP_SPEED).max(0.2);
        Self {
            from,
            to,
            move_s,
            dwell_s,
        }
    }
    fn duration(&self) -> f64 {
        self.move_s + self.dwell_s
    }
    fn at(&self, t: f64) -> [f64; ARM_JOINTS] {
        let s = (t / self.move_s).clamp(0.0, 1.0);
        if s >= 1.0 {
            return self.to;
        }
        let e = 0.5 - 0.5 * (std::f64::consts::PI * s).cos();
        std::array::from_fn(|k| self.from[k] + e * (self.to[k] - self.from[k]))
    }
}

/// Drives the follower through [`SWEEP_POSES`] while recording, from and back to the pose it
/// was in when the episode started, then reports itself done (the episode ends). The gripper
/// stays where it was. Holds the last command outside recording (countdown, reset).
pub struct SweepLeader {
    gripper: GripperCalibration,
    legs: Vec<Leg>,
    elapsed: f64,
    last: Option<[f64; JOINTS]>,
    done: bool,
}

impl SweepLeader {
    /// The sweep over [`SWEEP_POSES`] for an arm whose gripper calibration is `gripper`.
    pub fn new(gripper: GripperCalibration) -> Self {
        Self {
            gripper,
            legs: Vec::new(),
            elapsed: 0.0,
            last: None,
            done: false,
        }
    }

    /// The sweep's length from `start` (follower arm joints), s.
    pub fn duration_from(&self, start: &[f64; ARM_JOINTS]) -> f64 {
        Self::plan(start).iter().map(Leg::duration).sum()
    }

    fn plan(start: &[f64; ARM_JOINTS]) -> Vec<Leg> {
        let mut legs = Vec::with_capacity(SWEEP_POSES.len() + 1);
        let mut from = *start;
        for p in &SWEEP_POSES {
            legs.push(Leg::new(from, *p, SWEEP_DWELL_S));
            from = *p;
        }
        legs.push(Leg::new(from, *start, SWEEP_DWELL_S));
        legs
    }

    /// The follower command in leader space (gripper mapped back).
    fn hold(&self, command: &[f64; JOINTS]) -> [f64; JOINTS] {
        let mut q = *command;
        q[ARM_JOINTS] = self.gripper.follower_to_leader(command[ARM_JOINTS]);
        q
    }

    fn target_at(&self, t: f64) -> Option<[f64; ARM_JOINTS]> {
        let mut t = t;
        for leg in &self.legs {
            if t < leg.duration() {
                return Some(leg.at(t));
            }
            t -= leg.duration();
        }
        None
    }
}

impl Leader for SweepLeader {
    fn name(&self) -> &str {
        "sweep"
    }
    fn start_episode(&mut self, input: &LeaderInput) -> Result<(), LeaderError> {
        let start = self.hold(input.command);
        let arm: [f64; ARM_JOINTS] = std::array::from_fn(|k| start[k]);
        self.legs = Self::plan(&arm);
        self.elapsed = 0.0;
        self.last = Some(start);
        self.done = false;
        Ok(())
    }
    fn read(&mut self, input: &LeaderInput) -> Result<LeaderOutput, LeaderError> {
        let mut target = self.last.unwrap_or_else(|| self.hold(input.command));
        if input.recording && !self.done {
            // The gripper keeps the start's value `last` holds.
            match self.target_at(self.elapsed) {
                Some(arm) => target[..ARM_JOINTS].copy_from_slice(&arm),
                None => self.done = true,
            }
            self.elapsed += input.dt;
        }
        self.last = Some(target);
        Ok(LeaderOutput {
            target,
            state: Some(JointState {
                position: target,
                ..Default::default()
            }),
            done: self.done,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::station::arm::START_POSE;

    fn gripper() -> GripperCalibration {
        GripperCalibration {
            leader_open: 0.8298,
            leader_close: -0.0552,
            follower_open: 1.6214,
            follower_close: 0.6197,
            finger_open: 0.037,
            finger_close: 0.0,
        }
    }

    /// Runs the sweep from `start` at 50 Hz: every target it gives while recording.
    fn run(leader: &mut SweepLeader, start: [f64; JOINTS]) -> Vec<LeaderOutput> {
        let follower = JointState::default();
        let input = |recording| LeaderInput {
            follower: &follower,
            command: &start,
            world: None,
            recording,
            dt: 0.02,
        };
        leader.start_episode(&input(true)).unwrap();
        let mut out = Vec::new();
        for _ in 0..10_000 {
            let o = leader.read(&input(true)).unwrap();
            out.push(o);
            if o.done {
                break;
            }
        }
        out
    }

    #[test]
    fn the_sweep_visits_every_pose_slowly_and_returns() {
        let g = gripper();
        let mut start = [0.0; JOINTS];
        start[..ARM_JOINTS].copy_from_slice(&START_POSE);
        start[ARM_JOINTS] = 1.2;
        let mut leader = SweepLeader::new(g);
        let out = run(&mut leader, start);
        let last = out.last().unwrap();
        assert!(last.done, "the sweep ends");
        let expected_s = leader.duration_from(&START_POSE);
        assert!((out.len() as f64 * 0.02 - expected_s).abs() < 0.05);
        // It holds still at every pose for the dwell (within a tick of its start).
        for p in &SWEEP_POSES {
            let held = out
                .iter()
                .filter(|o| {
                    o.target[..ARM_JOINTS]
                        .iter()
                        .zip(p)
                        .all(|(a, b)| (a - b).abs() < 1e-12)
                })
                .count();
            assert!(held as f64 >= SWEEP_DWELL_S / 0.02 - 1.0, "{p:?}: {held}");
        }
        // Back where it started, gripper never moved (in leader space, what the follower had).
        for (a, b) in last.target[..ARM_JOINTS].iter().zip(&START_POSE) {
            assert!((a - b).abs() < 1e-12);
        }
        let grip = g.follower_to_leader(1.2);
        assert!(out.iter().all(|o| o.target[ARM_JOINTS] == grip));
        assert!((g.leader_to_follower(grip) - 1.2).abs() < 1e-12);
        // No joint faster than the sweep's speed.
        let mut prev = start;
        prev[ARM_JOINTS] = grip;
        for o in &out {
            for (a, b) in o.target[..ARM_JOINTS].iter().zip(&prev) {
                assert!((a - b).abs() <= SWEEP_SPEED * 0.02 * 1.001);
            }
            prev = o.target;
        }
    }

    #[test]
    fn outside_recording_the_sweep_holds() {
        let g = gripper();
        let mut leader = SweepLeader::new(g);
        let start = [0.1, -0.9, 1.1, 0.0, -0.2, 0.0, 1.0];
        let follower = JointState::default();
        let input = LeaderInput {
            follower: &follower,
            command: &start,
            world: None,
            recording: false,
            dt: 0.02,
        };
        for _ in 0..5 {
            let o = leader.read(&input).unwrap();
            assert_eq!(o.target[..ARM_JOINTS], start[..ARM_JOINTS]);
            assert!(!o.done);
        }
    }
}
