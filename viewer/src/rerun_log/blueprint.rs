//! The viewer layout sent from Rust: the 3D scene beside the camera views (colour, with depth
//! on a second tab), plots below.

use rerun::blueprint::{
    Blueprint, ContainerLike, Horizontal, Spatial2DView, Spatial3DView, Tabs, TextLogView,
    TimeSeriesView, Vertical,
};

use super::paths;

/// The geomvla layout for `cameras` (in episode order) and `arms`.
pub fn blueprint(cameras: &[String], arms: &[String]) -> Blueprint {
    // Each camera: its colour image first, its depth on a second tab (drawn together, the
    // depth colour map would hide the colour).
    let camera_views: Vec<ContainerLike> = cameras
        .iter()
        .map(|c| {
            Tabs::new([
                Spatial2DView::new(c.as_str())
                    .with_origin(paths::camera(c))
                    .with_contents(["+ $origin/**", "- $origin/depth"])
                    .into(),
                Spatial2DView::new(format!("{c} depth"))
                    .with_origin(paths::camera(c))
                    .with_contents(["+ $origin/depth"])
                    .into(),
            ])
            .into()
        })
        .collect();
    // The 3D scene without the depth images: back-projected, their far pixels would stretch
    // the view's bounds past the table (the lifted cloud shows the same points).
    let scene_contents: Vec<String> = std::iter::once(format!("+ {}/**", paths::WORLD))
        .chain(
            cameras
                .iter()
                .map(|c| format!("- {}", paths::camera_depth(c))),
        )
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
                Spatial3DView::new("scene")
                    .with_origin(paths::WORLD)
                    .with_contents(scene_contents)
                    .into(),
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
