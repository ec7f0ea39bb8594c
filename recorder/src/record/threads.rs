//! The results of a session's joined threads: a camera thread's statistics (a panic is a
//! failed camera) and the text of a panic.

use crate::devices::cameras::CameraStats;

/// A camera thread's statistics; a thread that panicked is a failed camera, not zero frames.
pub fn joined_camera(camera: String, joined: std::thread::Result<CameraStats>) -> CameraStats {
    joined.unwrap_or_else(|e| CameraStats {
        camera,
        error: Some(format!("camera thread panicked: {}", panic_text(&e))),
        ..Default::default()
    })
}

pub(super) fn panic_text(e: &Box<dyn std::any::Any + Send>) -> String {
    e.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| e.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_camera_thread_that_panics_is_reported_as_a_failed_camera() {
        let joined = std::thread::spawn(|| -> CameraStats { panic!("sensor gone") }).join();
        let stats = joined_camera("wrist".into(), joined);
        assert_eq!(stats.camera, "wrist");
        let error = stats.error.unwrap_or_default();
        assert!(
            error.contains("panicked") && error.contains("sensor gone"),
            "{error}"
        );
    }
}
