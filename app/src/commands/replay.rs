//! `geomvla replay`: an episode (and optionally a policy's predictions on it) into Rerun.

use anyhow::Result;
use clap::Args;
use geomvla_viewer::cloud::DEFAULT_CLOUD_STRIDE;
use geomvla_viewer::episode_source::EpisodeSource;
use geomvla_viewer::rerun_log::{
    DEFAULT_QUEUE, FrameLogOptions, Logger, LoggerStats, SinkSpec, blueprint, open_sink,
};
use geomvla_viewer::runtime::replay::{ReplayOptions, ReplaySummary, replay};
use geomvla_viewer::runtime::runner::PolicyRunner;
use std::path::PathBuf;

/// `geomvla replay` arguments.
#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// The episode (`episode_NNNNNN.mcap`).
    pub episode: PathBuf,
    /// A checkpoint directory to query on the recorded observations (default: the built-in
    /// trained `sim` policy).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Play the episode without querying any policy.
    #[arg(long, conflicts_with = "policy")]
    pub no_policy: bool,
    /// Log every n-th step.
    #[arg(long, default_value_t = 1)]
    pub every: usize,
    /// Playback speed (1 = as recorded); without it the replay runs as fast as it can and
    /// logs every frame.
    #[arg(long)]
    pub speed: Option<f64>,
    /// Query the policy every n steps (default: its action-chunk length).
    #[arg(long)]
    pub query_every: Option<usize>,
    /// Seed of the policy's flow noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Rerun sink: spawn, connect[=URL], save=FILE.rrd (or FILE.rrd), serve.
    #[arg(long, default_value = "spawn")]
    pub rerun: SinkSpec,
    /// Lift every n-th pixel (in x and y) into the point cloud.
    #[arg(long, default_value_t = DEFAULT_CLOUD_STRIDE)]
    pub cloud_stride: usize,
}

/// Replays an episode into `sink`; returns the summary and the logger's counters.
pub fn replay_to(
    source: &EpisodeSource,
    policy: Option<&PolicyRunner>,
    sink: &SinkSpec,
    options: &ReplayOptions,
) -> Result<(ReplaySummary, LoggerStats)> {
    let meta = source.meta();
    let cameras: Vec<String> = meta.cameras.iter().map(|c| c.name.clone()).collect();
    let id = format!(
        "{}-seed{}",
        source
            .path()
            .file_stem()
            .map_or("episode".into(), |s| s.to_string_lossy()),
        options.seed
    );
    let opened = open_sink(sink, &id, blueprint(&cameras, &meta.arms))?;
    let logger = Logger::start(opened.rec, FrameLogOptions::default(), DEFAULT_QUEUE);
    logger.text(
        0,
        0.0,
        "INFO",
        format!(
            "{}: task {}, \"{}\"",
            source.path().display(),
            meta.task,
            meta.instruction
        ),
    );
    let summary = replay(source, policy, Some(&logger), options, |_, _| {})?;
    logger.text(
        summary.steps.saturating_sub(1) as u64,
        source.time_s(source.len() - 1),
        "INFO",
        summary.text(),
    );
    let stats = logger.finish()?;
    Ok((summary, stats))
}

/// Runs `geomvla replay`; returns the text to print.
pub fn run(args: ReplayArgs) -> Result<String> {
    let source = EpisodeSource::open(&args.episode)?;
    let policy = if args.no_policy {
        None
    } else {
        Some(crate::policy_source::policy_or_builtin(
            args.policy.as_deref(),
        )?)
    };
    let mut out = String::new();
    if let Some(p) = &policy
        && !p.trained()
    {
        out += &format!(
            "note: {} holds UNTRAINED (random) weights\n",
            p.dir().display()
        );
    }
    let options = ReplayOptions {
        every: args.every,
        query_every: args.query_every,
        speed: args.speed,
        seed: args.seed,
        cloud_stride: args.cloud_stride,
    };
    let (summary, stats) = replay_to(&source, policy.as_ref(), &args.rerun, &options)?;
    out += &summary.text();
    out += &format!("rerun ({}): {}\n", args.rerun, stats.counts_text());
    Ok(out)
}
