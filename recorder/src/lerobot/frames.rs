//! One episode encoded: its colour frames appended to the cameras' videos (one thread per
//! camera decodes the JPEGs, counts the histograms and runs the H.264 encoder), its depth maps
//! as 16-bit PNGs, its frame table as one record batch, and its statistics.

use std::collections::BTreeMap;
use std::io::Cursor;

use arrow_array::RecordBatch;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};

use super::error::ExportError;
use super::layout::{Layout, depth_key, image_key};
use super::source::{SourceEpisode, SourceImage};
use super::stats::{ChannelHistogram, FeatureStats};
use super::tables::Columns;
use super::video::VideoStream;

/// An episode written into the dataset's files, with what its metadata row needs.
pub struct EncodedEpisode {
    /// Its index in the dataset.
    pub episode_index: i64,
    /// Its task.
    pub task: String,
    /// Frames.
    pub length: u64,
    /// Global index of its first frame.
    pub from_index: i64,
    /// Per camera, `(from_timestamp, to_timestamp)` in its video file.
    pub video_span: Vec<(f64, f64)>,
    /// Its rows of the frame table.
    pub data: RecordBatch,
    /// Numeric features: `(dim, frame-major values)`.
    pub values: BTreeMap<String, (usize, Vec<f64>)>,
    /// Image features: pixel histograms.
    pub histograms: BTreeMap<String, ChannelHistogram>,
    /// Its statistics per feature.
    pub stats: BTreeMap<String, FeatureStats>,
}

/// What one camera's thread produced.
struct CameraOutput {
    histogram: ChannelHistogram,
    depth: Option<(ChannelHistogram, Vec<Vec<u8>>)>,
    span: (f64, f64),
}

/// Encodes `source` as episode `episode_index`, its first frame being global frame
/// `from_index`, into `videos` (one per layout camera).
pub fn encode_episode(
    source: &SourceEpisode,
    layout: &Layout,
    videos: &mut [VideoStream],
    episode_index: u64,
    from_index: u64,
    task_index: i64,
) -> Result<EncodedEpisode, ExportError> {
    let n = source.frames.len();
    let outputs: Vec<Result<CameraOutput, ExportError>> = std::thread::scope(|s| {
        let handles: Vec<_> = videos
            .iter_mut()
            .zip(&source.images)
            .map(|(video, images)| s.spawn(move || encode_camera(source, video, images)))
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(ExportError::output(&source.path)(
                        "a video encoding thread panicked".into(),
                    ))
                })
            })
            .collect()
    });
    let mut histograms = BTreeMap::new();
    let mut depth_pngs = Vec::new();
    let mut video_span = Vec::new();
    for ((cam, _, _), out) in layout.cameras.iter().zip(outputs) {
        let out = out?;
        histograms.insert(image_key(cam), out.histogram);
        if let Some((h, pngs)) = out.depth {
            histograms.insert(depth_key(cam), h);
            depth_pngs.push((depth_key(cam), pngs));
        }
        video_span.push(out.span);
    }

    let dim = source.frames[0].state.len();
    let state: Vec<f32> = source.frames.iter().flat_map(|f| f.state.clone()).collect();
    let action: Vec<f32> = source
        .frames
        .iter()
        .flat_map(|f| f.action.clone())
        .collect();
    let fps = f64::from(layout.fps);
    let timestamp: Vec<f32> = (0..n).map(|i| (i as f64 / fps) as f32).collect();
    let frame_index: Vec<i64> = (0..n as i64).collect();
    let index: Vec<i64> = (0..n as i64).map(|i| i + from_index as i64).collect();

    let mut c = Columns::default();
    c.vectors("observation.state", &state, dim);
    c.vectors("action", &action, dim);
    for (key, pngs) in &depth_pngs {
        c.images(key, pngs);
    }
    c.float32("timestamp", timestamp.iter().copied());
    c.int64("frame_index", frame_index.iter().copied());
    c.int64("episode_index", (0..n).map(|_| episode_index as i64));
    c.int64("index", index.iter().copied());
    c.int64("task_index", (0..n).map(|_| task_index));
    let data = c.into_batch(&source.path, vec![])?;

    let widen = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect::<Vec<_>>();
    let ints = |v: &[i64]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    let mut values = BTreeMap::new();
    values.insert("observation.state".to_string(), (dim, widen(&state)));
    values.insert("action".to_string(), (dim, widen(&action)));
    values.insert("timestamp".to_string(), (1, widen(&timestamp)));
    values.insert("frame_index".to_string(), (1, ints(&frame_index)));
    values.insert(
        "episode_index".to_string(),
        (1, vec![episode_index as f64; n]),
    );
    values.insert("index".to_string(), (1, ints(&index)));
    values.insert("task_index".to_string(), (1, vec![task_index as f64; n]));

    let mut stats = BTreeMap::new();
    for (key, (d, v)) in &values {
        stats.insert(key.clone(), FeatureStats::of_vectors(v, *d));
    }
    for (key, h) in &histograms {
        stats.insert(key.clone(), FeatureStats::of_histogram(h));
    }
    Ok(EncodedEpisode {
        episode_index: episode_index as i64,
        task: source.task.clone(),
        length: n as u64,
        from_index: from_index as i64,
        video_span,
        data,
        values,
        histograms,
        stats,
    })
}

/// One camera's share of an episode: decode, count, encode (and the depth PNGs).
fn encode_camera(
    source: &SourceEpisode,
    video: &mut VideoStream,
    images: &[SourceImage],
) -> Result<CameraOutput, ExportError> {
    let from = video.next_timestamp();
    video.start_episode();
    let mut histogram = ChannelHistogram::rgb();
    let mut depth = images.first().and_then(|i| i.depth_mm.as_ref()).map(|_| {
        (
            ChannelHistogram::depth_mm(),
            Vec::with_capacity(images.len()),
        )
    });
    let mut last: Option<(u64, Vec<u8>)> = None;
    for img in images {
        // Consecutive grid points may share a camera frame: decode it once.
        let rgb = match &last {
            Some((stamp, rgb)) if *stamp == img.stamp_ns => rgb.clone(),
            _ => {
                let decoded = image::load_from_memory(&img.color).map_err(|e| {
                    ExportError::input(
                        &source.path,
                        format!("colour frame at {} ns does not decode: {e}", img.stamp_ns),
                    )
                })?;
                decoded.to_rgb8().into_raw()
            }
        };
        histogram.add_rgb(&rgb);
        video.push_rgb(&rgb)?;
        if let (Some((h, pngs)), Some(mm)) = (depth.as_mut(), img.depth_mm.as_ref()) {
            h.add_depth(mm);
            pngs.push(depth_png(source, img, mm, video.size())?);
        }
        last = Some((img.stamp_ns, rgb));
    }
    Ok(CameraOutput {
        histogram,
        depth,
        span: (from, video.next_timestamp()),
    })
}

/// A depth map as a 16-bit greyscale PNG of the colour frame's size.
fn depth_png(
    source: &SourceEpisode,
    img: &SourceImage,
    mm: &[u16],
    (w, h): (u32, u32),
) -> Result<Vec<u8>, ExportError> {
    let pixels = w as usize * h as usize;
    if mm.len() != pixels {
        return Err(ExportError::input(
            &source.path,
            format!(
                "depth at {} ns has {} pixels, its colour frame {pixels}",
                img.stamp_ns,
                mm.len()
            ),
        ));
    }
    // `PngEncoder` takes 16-bit samples in native byte order (it writes them big-endian).
    let mut out = Vec::new();
    let bytes: Vec<u8> = mm.iter().flat_map(|v| v.to_ne_bytes()).collect();
    PngEncoder::new_with_quality(Cursor::new(&mut out), CompressionType::Fast, FilterType::Up)
        .write_image(&bytes, w, h, ExtendedColorType::L16)
        .map_err(|e| ExportError::output(&source.path)(format!("depth PNG: {e}")))?;
    Ok(out)
}
