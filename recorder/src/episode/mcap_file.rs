//! The parts of an episode file that every writer of one writes the same way (the episode
//! writer, its writer thread, recovery): the attachments, the `geomvla.episode` record, and
//! closing the file so its summary and footer reach the disk.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use mcap::records::Metadata;
use mcap::{Attachment, Writer};

use super::error::EpisodeError;
use super::meta::{EPISODE_METADATA, EpisodeMeta};

/// A file to store inside the episode as an MCAP attachment (URDFs, station config).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EpisodeAttachment {
    /// File name, for example `vx300s.urdf`.
    pub name: String,
    /// Media type, for example `application/xml` or `application/toml`.
    pub media_type: String,
    /// File contents.
    pub data: Vec<u8>,
}

/// An episode file being written.
pub(super) type McapWriter = Writer<BufWriter<File>>;

/// Stores each attachment (URDFs, the station file) in the file at `path`.
pub(super) fn write_attachments(
    w: &mut McapWriter,
    attachments: &[EpisodeAttachment],
    path: &Path,
) -> Result<(), EpisodeError> {
    for a in attachments {
        w.attach(&Attachment {
            log_time: 0,
            create_time: 0,
            name: a.name.clone(),
            media_type: a.media_type.clone(),
            data: a.data.as_slice().into(),
        })
        .map_err(|e| EpisodeError::mcap(path, e))?;
    }
    Ok(())
}

/// Writes `meta` as the `geomvla.episode` record (the last one in a file is what readers take).
pub(super) fn write_episode_meta(
    w: &mut McapWriter,
    meta: &EpisodeMeta,
    path: &Path,
) -> Result<(), EpisodeError> {
    w.write_metadata(&Metadata {
        name: EPISODE_METADATA.into(),
        metadata: meta.to_metadata(),
    })
    .map_err(|e| EpisodeError::mcap(path, e))
}

/// Writes the summary and footer and flushes the file at `path` to the operating system.
pub(super) fn finish_file(mut w: McapWriter, path: &Path) -> Result<(), EpisodeError> {
    w.finish().map_err(|e| EpisodeError::mcap(path, e))?;
    let mut inner = w.into_inner();
    std::io::Write::flush(&mut inner).map_err(|e| EpisodeError::io(path, e))
}
