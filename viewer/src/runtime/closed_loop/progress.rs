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
    /// Where that nearest object's centre was in the tool frame at the first close command
    /// (x along the fingers, y along the closing axis, z across them), metres, and its half
    /// width along the closing axis: the open fingers (37 mm from the middle) take the
    /// object only if `|y| + half width` fits between them and x, z put it beside the
    /// fingers.
    pub first_close_in_tool: Option<FirstClose>,
}

/// The nearest graspable object as the tool saw it when the gripper was first commanded
/// closed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FirstClose {
    /// The object's centre in the tool frame, metres.
    pub offset_m: [f64; 3],
    /// The object's half extent along the fingers' closing axis, metres.
    pub half_width_m: f64,
}

impl SimProgress {
    /// Updates with the world after one control step (arm 0 is the follower) whose command
    /// closed the gripper (`closing`) or not.
    pub(super) fn observe(progress: &mut Option<SimProgress>, world: &SimWorld, closing: bool) {
        let t_base_ee = world.ee_pose(0);
        let tool = t_base_ee.translation.vector;
        let nearest = world
            .objects
            .iter()
            .filter(|o| o.graspable)
            .map(|o| ((o.pose.translation.vector - tool).norm(), o))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        let closest = nearest.map_or(f64::INFINITY, |(d, _)| d);
        let held = world.objects.iter().any(|o| o.held);
        let p = progress.get_or_insert(SimProgress {
            closest_approach_m: f64::INFINITY,
            farthest_from_start_m: 0.0,
            start: [tool.x, tool.y, tool.z],
            steps_holding: 0,
            first_close_m: None,
            first_close_in_tool: None,
        });
        if closing && p.first_close_m.is_none() {
            p.first_close_m = Some(closest);
            p.first_close_in_tool = nearest.map(|(_, o)| {
                let c = t_base_ee.inverse_transform_point(&o.pose.translation.vector.into());
                let closing_axis =
                    nalgebra::Unit::new_normalize(t_base_ee.rotation * nalgebra::Vector3::y());
                FirstClose {
                    offset_m: [c.x, c.y, c.z],
                    half_width_m: o.shape.half_extent_along_base(&o.pose, &closing_axis),
                }
            });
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
        let seen = p.unwrap().first_close_in_tool.unwrap();
        let offset = nalgebra::Vector3::from(seen.offset_m);
        assert!((offset.norm() - at_first_close).abs() < 1e-12);
        // Later closes, nearer or not, do not replace the first.
        let tool = world.ee_pose(0).translation.vector;
        world.objects[0].pose.translation.vector = tool;
        SimProgress::observe(&mut p, &world, true);
        let p = p.unwrap();
        assert!(at_first_close > 0.05, "{at_first_close}");
        assert_eq!(p.first_close_m, Some(at_first_close));
        assert_eq!(p.first_close_in_tool, Some(seen));
        assert!(p.closest_approach_m < 1e-12);
    }

    #[test]
    fn progress_sees_the_nearest_object_in_the_tool_frame_at_the_first_close() {
        let station = StationConfig::builtin_sim().unwrap();
        let mut world = SimWorld::new(station, Task::StackBlocks.layout(0));
        // The red block 4 mm off the closing axis' middle and turned 30° about the fingers.
        let t_base_ee = world.ee_pose(0);
        let turn = nalgebra::UnitQuaternion::from_euler_angles(30f64.to_radians(), 0.0, 0.0);
        world.objects[0].pose = t_base_ee
            * nalgebra::Isometry3::from_parts(
                nalgebra::Translation3::new(0.001, 0.004, -0.002),
                turn,
            );
        let mut p = None;
        SimProgress::observe(&mut p, &world, true);
        let seen = p.unwrap().first_close_in_tool.unwrap();
        for (a, b) in seen.offset_m.iter().zip([0.001, 0.004, -0.002]) {
            assert!((a - b).abs() < 1e-12, "{:?}", seen.offset_m);
        }
        // A 40 mm cube turned 30° about the tool's x: 20 mm (cos 30° + sin 30°) across the fingers.
        let across = 0.02 * (30f64.to_radians().cos() + 30f64.to_radians().sin());
        assert!(
            (seen.half_width_m - across).abs() < 1e-9,
            "{}",
            seen.half_width_m
        );
    }
}
