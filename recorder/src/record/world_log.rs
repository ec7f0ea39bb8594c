//! What the control thread records of the simulated world each tick: `/tf` (cameras and arm
//! bases in the station frame), the body poses, and the snapshot the simulated cameras render
//! (in lockstep when the pacing is simulated).

use super::control_thread::ControlThread;
use super::{BASE_FRAME, RecordError};
use crate::devices::cameras::{SnapshotBoard, WorldSnapshot};
use crate::episode::{BodyPose, Transform, arm_base_frame_id, camera_frame_id};
use crate::sim::{SimWorld, camera_due};

/// Hands the simulated cameras `world` as it stands at `stamp` (tick `tick` of layout
/// `layout`) to render.
pub(super) fn publish_world(
    board: &SnapshotBoard,
    world: &SimWorld,
    stamp: u64,
    tick: u64,
    layout: u64,
) {
    board.publish(WorldSnapshot {
        world: world.clone(),
        stamp_ns: stamp,
        tick,
        layout,
    });
}

impl ControlThread {
    /// Publishes the world for the cameras and records `/tf` and body poses.
    pub(super) fn record_world(
        &mut self,
        stamp: u64,
        tick: u64,
        step: usize,
        layout: u64,
    ) -> Result<(), RecordError> {
        let Some(world) = self.control.robot.world() else {
            return Ok(());
        };
        let lockstep = self.lockstep_cameras > 0;
        let due = camera_due(step, self.station.control_hz, self.station.camera_hz);
        let mut transforms: Vec<Transform> = (0..world.station.cameras.len())
            .map(|c| Transform {
                parent: BASE_FRAME.into(),
                child: camera_frame_id(&world.station.cameras[c].name),
                t_parent_child: world.camera_pose(c),
            })
            .collect();
        for a in &world.station.arms {
            transforms.push(Transform {
                parent: BASE_FRAME.into(),
                child: arm_base_frame_id(&a.name),
                t_parent_child: a.t_base_arm,
            });
        }
        let bodies: Vec<BodyPose> = world
            .body_poses()
            .into_iter()
            .map(|b| BodyPose {
                id: b.id,
                name: b.name,
                t_frame_body: b.pose,
            })
            .collect();
        if !lockstep || due {
            publish_world(&self.board, world, stamp, tick, layout);
        }
        self.sink.record_transforms(stamp, transforms);
        self.sink.record_body_poses(stamp, BASE_FRAME, bodies);
        if lockstep && due {
            self.board.wait_rendered(self.lockstep_cameras);
            if self.board.is_closed() {
                return Err(RecordError::Setup(
                    "a simulated camera failed (see the camera report)".into(),
                ));
            }
        }
        Ok(())
    }

    /// Outside recording in real time (countdown, reset) the simulated cameras still render
    /// the world as it is when a frame is due, for a live display; in lockstep they render
    /// recorded ticks only.
    pub(super) fn show_world(&self, stamp: u64, tick: u64, layout: u64) {
        let due = camera_due(
            tick as usize,
            self.station.control_hz,
            self.station.camera_hz,
        );
        if self.sim_cameras
            && self.lockstep_cameras == 0
            && due
            && let Some(world) = self.control.robot.world()
        {
            publish_world(&self.board, world, stamp, tick, layout);
        }
    }
}
