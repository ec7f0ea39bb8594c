//! False-colour images of depth maps for people (depth PNGs in the viewer and reports).

/// Turbo colormap (Anton Mikhailov, Google 2019) through its published degree-5 polynomial
/// approximation (Ruofei Du, Apache-2.0), at `t ∈ [0, 1]` (clamped): near-black blue → cyan →
/// green → yellow → red → dark red.
pub fn turbo(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let poly = |c: [f64; 6]| {
        let v = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))));
        (v.clamp(0.0, 1.0) * 255.0).round() as u8
    };
    [
        poly([
            0.13572138,
            4.61539260,
            -42.66032258,
            132.13108234,
            -152.94239396,
            59.28637943,
        ]),
        poly([
            0.09140261,
            2.19418839,
            4.84296658,
            -14.18503333,
            4.27729857,
            2.82956604,
        ]),
        poly([
            0.10667330,
            12.64194608,
            -60.58204836,
            110.36276771,
            -89.90310912,
            27.34824973,
        ]),
    ]
}

/// Colours a depth image (millimetres, 0 = invalid) with [`turbo`]: `min_mm` (and nearer) is
/// dark blue, `max_mm` (and farther) dark red, invalid pixels black. Returns RGB8, 3 bytes
/// per pixel. When `max_mm <= min_mm` every valid pixel gets the colour of `t = 0`.
pub fn depth_colormap(depth_mm: &[u16], min_mm: u16, max_mm: u16) -> Vec<u8> {
    let span = max_mm.saturating_sub(min_mm) as f64;
    // One colour per possible depth value in range would be 64 K entries; a 1024-entry table
    // is finer than the eye can tell and keeps the map cheap for whole images.
    let lut: Vec<[u8; 3]> = (0..1024).map(|i| turbo(i as f64 / 1023.0)).collect();
    let mut out = Vec::with_capacity(3 * depth_mm.len());
    for &d in depth_mm {
        let rgb = if d == 0 {
            [0, 0, 0]
        } else if span == 0.0 {
            lut[0]
        } else {
            let t = (d.saturating_sub(min_mm) as f64 / span).min(1.0);
            lut[(t * 1023.0).round() as usize]
        };
        out.extend_from_slice(&rgb);
    }
    out
}
