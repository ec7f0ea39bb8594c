//! Where the Rerun stream goes, chosen on the command line with `--rerun`.

use std::path::PathBuf;
use std::str::FromStr;

use rerun::RecordingStream;
use rerun::blueprint::Blueprint;
use rerun::sink::MemorySinkStorage;

use crate::error::ViewerError;

/// The gRPC URL of a viewer started with plain `rerun`.
pub const DEFAULT_CONNECT_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

/// A Rerun sink.
#[derive(Clone, Debug, PartialEq)]
pub enum SinkSpec {
    /// Start a `rerun` viewer process (the `rerun` binary must be on `PATH`) and stream to it.
    Spawn,
    /// Stream to a running viewer at this gRPC URL.
    Connect(String),
    /// Write an `.rrd` file.
    Save(PathBuf),
    /// Serve the stream over gRPC for viewers to connect to (`rerun --connect`).
    Serve,
    /// Keep everything in memory (tests, benchmarks).
    Memory,
}

impl FromStr for SinkSpec {
    type Err = String;

    /// `spawn`, `connect`, `connect=<url>`, `save=<file.rrd>` (or just `<file.rrd>`),
    /// `serve`, `memory`.
    fn from_str(s: &str) -> Result<Self, String> {
        let (kind, arg) = s.split_once('=').map_or((s, None), |(k, a)| (k, Some(a)));
        match (kind, arg) {
            ("spawn", None) => Ok(Self::Spawn),
            ("connect", None) => Ok(Self::Connect(DEFAULT_CONNECT_URL.into())),
            ("connect", Some(url)) if !url.is_empty() => Ok(Self::Connect(url.into())),
            ("save", Some(path)) if !path.is_empty() => Ok(Self::Save(path.into())),
            ("serve", None) => Ok(Self::Serve),
            ("memory", None) => Ok(Self::Memory),
            (path, None) if path.ends_with(".rrd") => Ok(Self::Save(path.into())),
            _ => Err(format!(
                "unknown Rerun sink `{s}`: use spawn, connect[=URL], save=FILE.rrd, serve or memory"
            )),
        }
    }
}

impl std::fmt::Display for SinkSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Spawn => write!(f, "spawn"),
            Self::Connect(url) => write!(f, "connect={url}"),
            Self::Save(path) => write!(f, "save={}", path.display()),
            Self::Serve => write!(f, "serve"),
            Self::Memory => write!(f, "memory"),
        }
    }
}

/// An open recording stream and, for [`SinkSpec::Memory`], its storage.
pub struct OpenedSink {
    /// The stream to log to.
    pub rec: RecordingStream,
    /// The in-memory messages, for `memory`.
    pub memory: Option<MemorySinkStorage>,
}

/// Opens `spec` for recording `recording_id` (a fixed id makes saved files reproducible)
/// with `blueprint` as the viewer layout.
pub fn open_sink(
    spec: &SinkSpec,
    recording_id: &str,
    blueprint: Blueprint,
) -> Result<OpenedSink, ViewerError> {
    let err = |e: &dyn std::fmt::Display| ViewerError::Sink {
        sink: spec.to_string(),
        message: e.to_string(),
    };
    if let SinkSpec::Save(path) = spec
        && let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
    {
        std::fs::create_dir_all(dir).map_err(|e| err(&e))?;
    }
    let builder = rerun::RecordingStreamBuilder::new("geomvla")
        .recording_id(recording_id)
        .with_blueprint(blueprint);
    let mut memory = None;
    let rec = match spec {
        SinkSpec::Spawn => builder.spawn().map_err(|e| {
            let first = e.to_string().lines().next().unwrap_or_default().to_string();
            err(&format!(
                "cannot start the `rerun` viewer: {first} (install it with `cargo install \
                 rerun-cli --locked --version 0.36`, or use --rerun save=FILE.rrd)"
            ))
        })?,
        SinkSpec::Connect(url) => builder
            .connect_grpc_opts(url.clone())
            .map_err(|e| err(&e))?,
        SinkSpec::Save(path) => builder.save(path).map_err(|e| err(&e))?,
        SinkSpec::Serve => builder.serve_grpc().map_err(|e| err(&e))?,
        SinkSpec::Memory => {
            let (rec, storage) = builder.memory().map_err(|e| err(&e))?;
            memory = Some(storage);
            rec
        }
    };
    rec.set_log_time_enabled(false);
    rec.set_log_tick_enabled(false);
    Ok(OpenedSink { rec, memory })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sinks_parse_and_print_back() {
        for s in [
            "spawn",
            "serve",
            "memory",
            "connect=rerun+http://h:1/proxy",
            "save=a/b.rrd",
        ] {
            assert_eq!(s.parse::<SinkSpec>().unwrap().to_string(), s);
        }
        assert_eq!(
            "connect".parse::<SinkSpec>().unwrap(),
            SinkSpec::Connect(DEFAULT_CONNECT_URL.into())
        );
        assert_eq!(
            "out.rrd".parse::<SinkSpec>().unwrap(),
            SinkSpec::Save("out.rrd".into())
        );
        let e = "viewer".parse::<SinkSpec>().unwrap_err();
        assert!(e.contains("unknown Rerun sink `viewer`"), "{e}");
    }
}
