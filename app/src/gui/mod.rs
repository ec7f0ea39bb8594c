//! `geomvla gui`: the eframe app (wgpu backend) with the Collect and Debug screens.

pub mod background;
pub mod collect;
pub mod debug;
pub mod file_picker;
pub mod panels;
pub mod recent;
pub mod session;

use crate::frames::Loaders;
use collect::CollectScreen;
use debug::DebugScreen;
use geomvla_recorder::station::StationConfig;
use geomvla_viewer::rerun_log::SinkSpec;

/// Which screen is shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Screen {
    Collect,
    Debug,
}

/// The whole GUI; eframe and the kittest harness both draw it with [`Gui::ui`].
pub struct Gui {
    pub screen: Screen,
    pub collect: CollectScreen,
    pub debug: DebugScreen,
}

impl Gui {
    /// The GUI on `station`, with the Debug screen's `loaders`.
    pub fn new(station: StationConfig, loaders: Loaders) -> Self {
        Self {
            screen: Screen::Collect,
            collect: CollectScreen::new(station.clone()),
            debug: DebugScreen::new(station, loaders),
        }
    }

    /// Draws one frame.
    pub fn ui(&mut self, ui: &mut egui::Ui) {
        // An episode or checkpoint dropped on the window opens in the Debug screen.
        if ui.input(|i| !i.raw.dropped_files.is_empty()) {
            self.screen = Screen::Debug;
        }
        egui::Panel::top("screens").show(ui, |ui| {
            ui.horizontal(|ui| {
                ui.strong("geomvla");
                ui.selectable_value(&mut self.screen, Screen::Collect, "Collect");
                ui.selectable_value(&mut self.screen, Screen::Debug, "Debug");
                if self.screen == Screen::Debug
                    && self.collect.running()
                    && ui.button("Attach to the Collect session").clicked()
                {
                    self.debug
                        .attach(Box::new(self.collect.live_source()), true);
                }
            });
        });
        match self.screen {
            Screen::Collect => self.collect.ui(ui),
            Screen::Debug => {
                // The session keeps recording (and feeding an attached Debug view) off screen;
                // a preview stops until Collect is shown again.
                self.collect.pause_preview();
                self.collect.poll(ui.ctx());
                if self.collect.running() {
                    ui.ctx().request_repaint();
                }
                self.debug.ui(ui)
            }
        }
    }
}

impl eframe::App for Gui {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        Gui::ui(self, ui);
    }

    /// The panels are unfilled in a window ([`background`]): the clear colour is their colour.
    fn clear_color(&self, visuals: &egui::Visuals) -> [f32; 4] {
        background::clear_color(visuals)
    }
}

/// Opens the GUI on `station` in a window (wgpu backend), with the app's [`loaders`], and runs
/// it until it is closed.
pub fn run(station: StationConfig, sink: SinkSpec) -> anyhow::Result<()> {
    let loaders = loaders(&station, sink);
    let options = eframe::NativeOptions {
        renderer: eframe::Renderer::Wgpu,
        viewport: egui::ViewportBuilder::default()
            .with_title("geomvla")
            .with_inner_size([1400.0, 900.0]),
        ..Default::default()
    };
    // The 3D view's blit must match egui's render pass (no MSAA unless asked for).
    let msaa = u32::from(options.multisampling).max(1);
    eframe::run_native(
        "geomvla",
        options,
        Box::new(move |cc| {
            let rs = cc
                .wgpu_render_state
                .as_ref()
                .ok_or("eframe started without the wgpu renderer")?;
            geomvla_viewer::render3d::egui_view::install(rs, msaa);
            background::unfill_panels(&cc.egui_ctx);
            let mut gui = Gui::new(station, loaders);
            if let Some(file) = recent::default_file() {
                gui.debug.keep_recent(&file);
            }
            Ok(Box::new(gui))
        }),
    )
    .map_err(|e| anyhow::anyhow!("the GUI could not start: {e}"))
}

/// The loaders the app offers on `station`: episodes through the viewer's episode reader,
/// checkpoints through its policy runner, and single frames to the Rerun `sink`.
pub fn loaders(station: &StationConfig, sink: SinkSpec) -> Loaders {
    let station = station.clone();
    let sender = crate::frames::recorded::RerunSender::new(sink);
    Loaders {
        open_episode: Some(std::sync::Arc::new(crate::frames::recorded::open_episode)),
        load_policy: Some(std::sync::Arc::new(move |dir| {
            crate::frames::recorded::RunnerPolicy::load(dir, &station)
                .map(|p| Box::new(p) as Box<dyn crate::frames::Annotator>)
        })),
        send_to_rerun: Some(std::sync::Arc::new(move |f| sender.send(f))),
    }
}

/// A label followed by the widget `add` makes, the label naming the widget for screen
/// readers (and for tests that find widgets by label).
pub fn labelled(
    ui: &mut egui::Ui,
    text: &str,
    add: impl FnOnce(&mut egui::Ui) -> egui::Response,
) -> egui::Response {
    let label = ui.label(text);
    add(ui).labelled_by(label.id)
}

/// Whether a window can be opened here (a display server is reachable).
pub fn display_available() -> bool {
    ["DISPLAY", "WAYLAND_DISPLAY"]
        .iter()
        .any(|v| std::env::var_os(v).is_some_and(|s| !s.is_empty()))
}
