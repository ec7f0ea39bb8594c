//! Depth colormap for people: endpoints, clamping, invalid pixels, and a perceptual ramp.

// A failed unwrap is this test or benchmark failing, with its message.
#![allow(clippy::unwrap_used)]

use geomvla_recorder::sim::raster::{depth_colormap, turbo};

#[test]
fn endpoints_clamping_and_invalid_pixels() {
    let depth = [0u16, 300, 1300, 50, 5000, 800];
    let rgb = depth_colormap(&depth, 300, 1300);
    assert_eq!(rgb.len(), 3 * depth.len());
    let px = |i: usize| [rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]];
    assert_eq!(px(0), [0, 0, 0], "invalid depth must be black");
    assert_eq!(px(1), turbo(0.0));
    assert_eq!(px(2), turbo(1.0));
    assert_eq!(
        px(3),
        turbo(0.0),
        "nearer than min clamps to the near colour"
    );
    assert_eq!(
        px(4),
        turbo(1.0),
        "farther than max clamps to the far colour"
    );
    assert_eq!(px(5), turbo(0.5));
    // Degenerate range: every valid pixel gets the near colour, invalid stays black.
    let flat = depth_colormap(&[0, 10, 20], 500, 500);
    assert_eq!(flat, [[0, 0, 0], turbo(0.0), turbo(0.0)].concat());
}

#[test]
fn turbo_runs_dark_blue_to_green_to_dark_red() {
    let [r0, g0, b0] = turbo(0.0);
    assert!(
        r0 as u32 + g0 as u32 + b0 as u32 <= 100,
        "near end is dark: {:?}",
        turbo(0.0)
    );
    let [r, g, b] = turbo(0.15);
    assert!(b > r && b > g, "blue at 0.15: {:?}", turbo(0.15));
    let [r, g, b] = turbo(0.5);
    assert!(g > r && g > b, "green in the middle: {:?}", turbo(0.5));
    let [r, g, b] = turbo(0.9);
    assert!(r > g && r > b, "red at 0.9: {:?}", turbo(0.9));
    assert_eq!(turbo(-1.0), turbo(0.0));
    assert_eq!(turbo(2.0), turbo(1.0));
}
