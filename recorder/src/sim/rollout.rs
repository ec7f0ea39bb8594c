//! Running a scripted demonstration on the simulated station: expert (virtual leader) →
//! teleop mapping → clamped follower commands → world step, at the control rate.

use super::expert::ScriptedExpert;
use super::tasks::Task;
use super::world::SimWorld;
use crate::station::StationConfig;
use crate::station::arm::JOINTS;
use crate::station::leader_to_follower;

/// Result of one scripted episode.
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutOutcome {
    pub task: Task,
    pub seed: u64,
    pub success: bool,
    /// Control ticks simulated.
    pub steps: usize,
    /// Why the expert gave up, if it did.
    pub expert_failure: Option<String>,
}

/// One control tick as seen by a recorder: leader targets and the follower command sent.
pub struct RolloutTick<'a> {
    pub world: &'a SimWorld,
    pub step: usize,
    pub leader: [f64; JOINTS],
    pub follower_command: [f64; JOINTS],
}

/// Runs the scripted expert of `task` for `seed` on `station` for at most `max_steps` ticks,
/// calling `on_tick` after every world step.
pub fn run_scripted(
    station: &StationConfig,
    task: Task,
    seed: u64,
    max_steps: usize,
    mut on_tick: impl FnMut(&RolloutTick),
) -> RolloutOutcome {
    let mut world = SimWorld::new(station.clone(), task.layout(seed));
    let mut expert = ScriptedExpert::new(task, &world, 0);
    let gripper = station.arms[0].gripper;
    let mut steps = 0;
    while steps < max_steps {
        let Some(leader) = expert.next_action(&world) else {
            break;
        };
        let follower_command = leader_to_follower(&leader, &gripper);
        world.command(0, &follower_command);
        world.step();
        steps += 1;
        on_tick(&RolloutTick {
            world: &world,
            step: steps,
            leader,
            follower_command,
        });
    }
    RolloutOutcome {
        task,
        seed,
        success: task.success(&world),
        steps,
        expert_failure: expert.failure().map(str::to_string),
    }
}

/// Whether a camera running at `camera_hz` takes a frame at control tick `step` (1-based) of a
/// loop at `control_hz`: tick `s` covers `t = (s-1)/control_hz`, and a frame is due where
/// `⌊t·camera_hz⌋` advances, starting with the first tick (30 of every 50 ticks at 30/50 Hz).
pub fn camera_due(step: usize, control_hz: f64, camera_hz: f64) -> bool {
    let frame_index =
        |s: usize| ((s.saturating_sub(1) as f64 / control_hz) * camera_hz + 1e-9).floor() as u64;
    step <= 1 || frame_index(step) > frame_index(step - 1)
}

#[cfg(test)]
mod tests {
    #[test]
    fn cameras_at_30_hz_take_30_of_50_ticks() {
        let n = (1..=50)
            .filter(|&s| super::camera_due(s, 50.0, 30.0))
            .count();
        assert_eq!(n, 30);
    }
}
