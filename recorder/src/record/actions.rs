//! What the control thread does on each [`LifecycleAction`]: prepare the scene, open an
//! episode's writer, finish it in the background, discard it, or stop the session.

use super::control_thread::{ControlThread, Episodes};
use super::{RecordError, RecorderStatus};
use crate::episode::{EpisodeAttachment, EpisodeWriter};
use crate::lifecycle::{Lifecycle, LifecycleAction};

impl ControlThread {
    /// Carries out one lifecycle action; `true` when the session is over.
    pub(super) fn apply(
        &mut self,
        a: LifecycleAction,
        stamp: u64,
        lifecycle: &Lifecycle,
        ep: &mut Episodes,
    ) -> Result<bool, RecordError> {
        match a {
            LifecycleAction::PrepareScene => {
                self.control
                    .prepare_episode(self.options.seed + lifecycle.kept() as u64);
                ep.layout += 1;
                self.say(RecorderStatus::Countdown {
                    slot: lifecycle.kept(),
                });
            }
            LifecycleAction::StartRecording { .. } => {
                self.settle(ep)?;
                let n = self.session.next_episode()?;
                if self.options.write {
                    let mut meta = self.meta.clone();
                    meta.episode = n;
                    let mut attachments = vec![EpisodeAttachment {
                        name: crate::episode::station::STATION_ATTACHMENT.into(),
                        media_type: "application/toml".into(),
                        data: self.station.source_text.clone().into_bytes(),
                    }];
                    for arm in &self.station.arms {
                        attachments.extend(arm.urdf_files.iter().map(|(name, text)| {
                            EpisodeAttachment {
                                name: name.clone(),
                                media_type: "application/xml".into(),
                                data: text.clone().into_bytes(),
                            }
                        }));
                    }
                    let writer = EpisodeWriter::create(
                        &self.session.episode_path(n),
                        meta,
                        &attachments,
                        self.options.writer.clone(),
                    )?;
                    self.sink.open(writer, stamp);
                }
                self.control.start_episode()?;
                ep.current = Some(n);
                ep.step = 0;
                self.say(RecorderStatus::Recording { episode: n });
            }
            LifecycleAction::FinishEpisode { success } => {
                let auto = match (self.options.sim_task, self.control.robot.world()) {
                    (Some(task), Some(world)) => Some(task.success(world)),
                    _ => None,
                };
                let success = success.or(auto).unwrap_or(false);
                if let Some(n) = ep.current.take() {
                    ep.kept.push(n);
                }
                if let Some(writer) = self.sink.take() {
                    self.settle(ep)?;
                    ep.finishing = Some(
                        std::thread::Builder::new()
                            .name("episode-finish".into())
                            .spawn(move || writer.finish(success, None))
                            .map_err(|e| RecordError::Setup(format!("finish thread: {e}")))?,
                    );
                }
                self.say(RecorderStatus::Reset);
            }
            LifecycleAction::DiscardRecording => {
                // Dropping closes the file (waits for the writer threads), then it is deleted.
                drop(self.sink.take());
                if let Some(n) = ep.current.take() {
                    self.session.discard(n)?;
                    self.say(RecorderStatus::Discarded { episode: n });
                }
            }
            LifecycleAction::DiscardLast => {
                self.settle(ep)?;
                if let Some(n) = ep.kept.pop() {
                    self.session.discard(n)?;
                    self.say(RecorderStatus::Discarded { episode: n });
                }
            }
            LifecycleAction::Stop => return Ok(true),
        }
        Ok(false)
    }
}
