//! The viewer layout sent from Rust: the 3D scene beside the camera views, plots below.

use rerun::blueprint::{
    Blueprint, ContainerLike, Horizontal, Spatial2DView, Spatial3DView, TextLogView,
    TimeSeriesView, Vertical,
};

use super::paths;

/// The geomvla layout for `cameras` (in episode order) and `arms`.
pub fn blueprint(cameras: &[String], arms: &[String]) -> Blueprint {
    let camera_views: Vec<ContainerLike> = cameras
        .iter()
        .map(|c| {
            Spatial2DView::new(c.as_str())
                .with_origin(paths::camera(c))
                .into()
        })
        .collect();
    let joint_plots: Vec<ContainerLike> = arms
        .iter()
        .map(|a| {
            TimeSeriesView::new(format!("{a} joints"))
                .with_origin(format!("plots/joints/{a}"))
                .into()
        })
        .collect();
    let plots: Vec<ContainerLike> = joint_plots
        .into_iter()
        .chain([
            TimeSeriesView::new("gripper")
                .with_origin("plots/gripper")
                .into(),
            TimeSeriesView::new("action error")
                .with_origin("plots/action_error")
                .into(),
            TimeSeriesView::new("timings (ms)")
                .with_origin("plots/timings")
                .into(),
            TextLogView::new("log").with_origin(paths::LOG).into(),
        ])
        .collect();
    Blueprint::new(
        Vertical::new([
            Horizontal::new([
                Spatial3DView::new("scene").with_origin(paths::WORLD).into(),
                Vertical::new(camera_views).into(),
            ])
            .with_column_shares([3.0, 1.0])
            .into(),
            Horizontal::new(plots).into(),
        ])
        .with_row_shares([3.0, 1.0]),
    )
    .with_auto_views(false)
}
