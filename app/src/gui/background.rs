//! The window's background comes from the render pass's clear colour, not from egui's panel
//! fills. On a software rasteriser (Mesa's lavapipe) egui shades every pixel of a panel's fill,
//! about 40 ns each: one 1600×1000 panel costs 69 ms a frame, a cleared frame 5 ms
//! (`cargo bench --profile dev -p geomvla-tests --bench gui_frames`). With the panels left
//! unfilled and the clear colour set to the panel colour, the window looks the same.

/// Leaves every panel unfilled, in both themes (their strokes and contents stay).
pub fn unfill_panels(ctx: &egui::Context) {
    ctx.all_styles_mut(|s| s.visuals.panel_fill = egui::Color32::TRANSPARENT);
}

/// The panel colour of `visuals`' theme (egui's own for dark or light), as eframe's clear
/// colour.
pub fn clear_color(visuals: &egui::Visuals) -> [f32; 4] {
    let theme = if visuals.dark_mode {
        egui::Visuals::dark()
    } else {
        egui::Visuals::light()
    };
    theme.panel_fill.to_normalized_gamma_f32()
}
