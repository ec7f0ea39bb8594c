//! How close a simulated episode came, for policies that do not succeed yet: the tool's
//! closest approach to a graspable object, how far it moved, the steps holding an object and
//! where the gripper first closed.

use geomvla_recorder::sim::SimWorld;

/// Partial progress of a simulated episode, for policies that do not succeed yet.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimProgress {
    /// Closest the follower's tool centre came to the centre of any graspable object, metres.
    pub closest_approach_m: f64,
    /// Farthest the tool centre got from where it was after the first step, metres (a
    /// policy that hovers at its start pose shows here).
    pub farthest_from_start_m: f64,
    /// Where the tool centre was after the first step.
    start: [f64; 3],
    /// Control steps during which the follower held an object.
    pub steps_holding: usize,
    /// How far the tool centre was from the centre of the nearest graspable object when the
    /// policy first commanded the gripper closed (open probability under one half), metres;
    /// `None` if it never did. A policy that closes far from every object has not found one.
    pub first_close_m: Option<f64>,
}

impl SimProgress {
    /// Updates with the world after one control step (arm 0 is the follower) whose command
    /// closed the gripper (`closing`) or not.
    pub(super) fn observe(progress: &mut Option<SimProgress>, world: &SimWorld, closing: bool) {
        let tool = world.ee_pose(0).translation.vector;
        let closest = world
            .objects
            .iter()
            .filter(|o| o.graspable)
            .map(|o| (o.pose.translation.vector - tool).norm())
            .fold(f64::INFINITY, f64::min);
        let held = world.objects.iter().any(|o| o.held);
        let p = progress.get_or_insert(SimProgress {
            closest_approach_m: f64::INFINITY,
            farthest_from_start_m: 0.0,
            start: [tool.x, tool.y, tool.z],
            steps_holding: 0,
            first_close_m: None,
        });
        if closing && p.first_close_m.is_none() {
            p.first_close_m = Some(closest);
        }
        p.closest_approach_m = p.closest_approach_m.min(closest);
        let moved = (tool - nalgebra::Vector3::from(p.start)).norm();
        p.farthest_from_start_m = p.farthest_from_start_m.max(moved);
        p.steps_holding += usize::from(held);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use geomvla_recorder::sim::Task;
    use geomvla_recorder::station::StationConfig;

    #[test]
    fn progress_tracks_the_closest_approach_and_the_steps_holding() {
        let station = StationConfig::builtin_sim().unwrap();
        let mut world = SimWorld::new(station, Task::StackBlocks.layout(0));
        let tool = world.ee_pose(0).translation.vector;
        let nearest = world
            .objects
            .iter()
            .map(|o| (o.pose.translation.vector - tool).norm())
            .fold(f64::INFINITY, f64::min);
        let mut p = None;
        SimProgress::observe(&mut p, &world, false);
        let first = p.unwrap();
        assert!((first.closest_approach_m - nearest).abs() < 1e-12);
        assert_eq!(first.steps_holding, 0);
        assert_eq!(first.first_close_m, None);
        // A block under the tool and held: the approach drops to zero, holding counts.
        world.objects[0].pose.translation.vector = tool;
        world.objects[0].held = true;
        SimProgress::observe(&mut p, &world, false);
        SimProgress::observe(&mut p, &world, false);
        let p = p.unwrap();
        assert!(p.closest_approach_m < 1e-12);
        assert_eq!(p.steps_holding, 2);
        assert_eq!(p.farthest_from_start_m, 0.0);
        // The waist turns: the tool's distance from where it started is the farthest so far.
        let mut world = SimWorld::new(
            StationConfig::builtin_sim().unwrap(),
            Task::StackBlocks.layout(0),
        );
        let mut p = None;
        SimProgress::observe(&mut p, &world, false);
        let mut q = world.joint_state(0).position;
        q[0] += 0.2;
        for _ in 0..100 {
            world.command(0, &q);
            world.step();
        }
        let moved = (world.ee_pose(0).translation.vector - tool).norm();
        SimProgress::observe(&mut p, &world, false);
        let far = p.unwrap().farthest_from_start_m;
        assert!(moved > 0.02, "the tool moved {moved} m");
        assert!((far - moved).abs() < 1e-12, "{far} vs {moved}");
    }

    #[test]
    fn progress_keeps_the_distance_of_the_first_close_command() {
        let station = StationConfig::builtin_sim().unwrap();
        let mut world = SimWorld::new(station, Task::StackBlocks.layout(0));
        let nearest = |w: &SimWorld| {
            let tool = w.ee_pose(0).translation.vector;
            w.objects
                .iter()
                .filter(|o| o.graspable)
                .map(|o| (o.pose.translation.vector - tool).norm())
                .fold(f64::INFINITY, f64::min)
        };
        let mut p = None;
        SimProgress::observe(&mut p, &world, false);
        let at_first_close = nearest(&world);
        SimProgress::observe(&mut p, &world, true);
        assert_eq!(p.unwrap().first_close_m, Some(at_first_close));
        // Later closes, nearer or not, do not replace the first.
        let tool = world.ee_pose(0).translation.vector;
        world.objects[0].pose.translation.vector = tool;
        SimProgress::observe(&mut p, &world, true);
        let p = p.unwrap();
        assert!(at_first_close > 0.05, "{at_first_close}");
        assert_eq!(p.first_close_m, Some(at_first_close));
        assert!(p.closest_approach_m < 1e-12);
    }
}
