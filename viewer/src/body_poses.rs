//! The simulator's recorded body poses (`/sim/body_poses`) by time, and the task objects'
//! poses among them: what simulator tracks, patch geometry, and the privileged-state
//! diagnostic read.

use std::path::Path;

use geomvla_recorder::episode::messages::body_poses_from_msg;
use geomvla_recorder::episode::schema::{geomvla, stamp_ns};
use geomvla_recorder::episode::{EpisodeReader, topics};
use geomvla_recorder::sim::BodyPose;
use geomvla_recorder::sim::world::OBJECT_BODY_BASE;
use nalgebra::Isometry3;

use crate::error::{ViewerError, data_error};

/// The recorded body poses of an episode, by time.
#[derive(Clone, Debug, Default)]
pub struct BodyPoseTimeline {
    /// The frame the poses are given in (`base` on the simulated station).
    frame: String,
    /// Message stamps, ascending.
    stamps: Vec<u64>,
    /// Poses of every body at each stamp (`pose` = `T_frame_body`).
    poses: Vec<Vec<BodyPose>>,
}

impl BodyPoseTimeline {
    /// A timeline of `(stamp, poses)` entries in frame `frame` (sorted here).
    pub fn new(frame: impl Into<String>, mut entries: Vec<(u64, Vec<BodyPose>)>) -> Self {
        entries.sort_by_key(|e| e.0);
        let (stamps, poses) = entries.into_iter().unzip();
        Self {
            frame: frame.into(),
            stamps,
            poses,
        }
    }

    /// Reads `/sim/body_poses` of the episode at `path`. An episode without body poses (not
    /// recorded on the simulated station), or whose messages change frame, is an error naming
    /// the file. Bodies listed without a pose are left out.
    pub fn read(path: &Path) -> Result<Self, ViewerError> {
        let reader = EpisodeReader::open(path)?;
        if reader
            .channel(topics::BODY_POSES)
            .is_none_or(|c| c.message_count == 0)
        {
            return Err(no_poses(path));
        }
        let mut frame: Option<String> = None;
        let mut entries = Vec::new();
        for msg in reader.messages() {
            let msg = msg?;
            if msg.channel.topic != topics::BODY_POSES {
                continue;
            }
            let m: geomvla::BodyPoses = msg.decode(path)?;
            let stamp = m.timestamp.as_ref().map_or(msg.log_time, stamp_ns);
            match &frame {
                None => frame = Some(m.frame_id.clone()),
                Some(f) if f != &m.frame_id => {
                    return Err(data_error(
                        path,
                        format!(
                            "`{}` changes frame from `{f}` to `{}` at {stamp} ns",
                            topics::BODY_POSES,
                            m.frame_id
                        ),
                    ));
                }
                Some(_) => {}
            }
            let bodies = body_poses_from_msg(&m)
                .map_err(|e| {
                    data_error(
                        path,
                        format!("{} at {} ns: {e}", topics::BODY_POSES, msg.log_time),
                    )
                })?
                .into_iter()
                .map(|b| BodyPose {
                    id: b.id,
                    name: b.name,
                    pose: b.t_frame_body,
                })
                .collect();
            entries.push((stamp, bodies));
        }
        let frame = frame.ok_or_else(|| no_poses(path))?;
        Ok(Self::new(frame, entries))
    }

    /// The frame the poses are given in.
    pub fn frame(&self) -> &str {
        &self.frame
    }

    /// Number of messages.
    pub fn len(&self) -> usize {
        self.stamps.len()
    }

    /// Whether there are no messages.
    pub fn is_empty(&self) -> bool {
        self.stamps.is_empty()
    }

    /// The poses nearest in time to `stamp_ns` (the earlier one on a tie), if one is within
    /// `max_gap_ns`.
    pub fn nearest(&self, stamp_ns: u64, max_gap_ns: u64) -> Option<&[BodyPose]> {
        let after = self.stamps.partition_point(|&s| s < stamp_ns);
        let gap = |i: usize| self.stamps[i].abs_diff(stamp_ns);
        let best = match (
            after.checked_sub(1),
            (after < self.stamps.len()).then_some(after),
        ) {
            (Some(b), Some(a)) => Some(if gap(b) <= gap(a) { b } else { a }),
            (b, a) => b.or(a),
        }?;
        (gap(best) <= max_gap_ns).then(|| self.poses[best].as_slice())
    }
}

fn no_poses(path: &Path) -> ViewerError {
    data_error(
        path,
        format!(
            "no `{}` messages: simulator tracks need the body poses of an episode recorded on \
             the simulated station",
            topics::BODY_POSES
        ),
    )
}

/// The task objects' poses among the simulator's `bodies`, in the task's order (object `i` is
/// body `OBJECT_BODY_BASE + i`): the privileged state of
/// [`geomvla_model::config::GeomVlaConfig::privileged_objects`].
pub fn task_object_poses(bodies: &[BodyPose]) -> Vec<Isometry3<f64>> {
    let mut objects: Vec<(u16, Isometry3<f64>)> = bodies
        .iter()
        .filter(|b| b.id >= OBJECT_BODY_BASE)
        .map(|b| (b.id, b.pose))
        .collect();
    objects.sort_by_key(|(id, _)| *id);
    objects.into_iter().map(|(_, p)| p).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_objects_come_in_the_tasks_order_without_the_table_or_the_arms() {
        let body = |id: u16, x: f64| BodyPose {
            id,
            name: format!("body {id}"),
            pose: Isometry3::translation(x, 0.0, 0.0),
        };
        let bodies = [
            body(OBJECT_BODY_BASE + 1, 2.0),
            body(0, 9.0),
            body(OBJECT_BODY_BASE, 1.0),
            body(OBJECT_BODY_BASE - 1, 8.0),
        ];
        let xs: Vec<f64> = task_object_poses(&bodies)
            .iter()
            .map(|p| p.translation.vector.x)
            .collect();
        assert_eq!(xs, [1.0, 2.0]);
    }
}
