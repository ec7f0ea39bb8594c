//! The episode lifecycle, one state machine for the CLI and a future GUI: countdown →
//! recording (time limit) → reset period (teleop on, not recorded) → next countdown, with early
//! end, re-record (discard), stop and success/failure marks. It is pure: it takes the time and
//! events and returns [`LifecycleAction`]s for the recorder to carry out.

/// Operator (or leader) events.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LifecycleEvent {
    /// End the current phase now: the episode early (kept), the countdown or the reset.
    Next,
    /// Discard the episode being recorded (or, between episodes, the last one kept) and
    /// record it again.
    ReRecord,
    /// Mark the episode being recorded a success.
    MarkSuccess,
    /// Mark the episode being recorded a failure.
    MarkFailure,
    /// Stop the session (an episode being recorded is kept).
    Stop,
    /// The leader finished its demonstration (scripted expert): ends the episode like `Next`.
    LeaderDone,
}

/// Something that produces lifecycle events (keyboard, gamepad, GUI buttons).
pub trait EventSource: Send {
    /// Events since the last poll.
    fn poll_events(&mut self) -> Vec<LifecycleEvent>;
}

/// What the recorder must do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LifecycleAction {
    /// Set up the scene of the next episode (simulator: new layout) — a countdown starts.
    PrepareScene,
    /// Start recording episode number `slot` (0-based count of kept episodes).
    StartRecording { slot: u32 },
    /// Close the episode being recorded and keep it; `success` is the operator's mark.
    FinishEpisode { success: Option<bool> },
    /// Close and delete the episode being recorded.
    DiscardRecording,
    /// Delete the last kept episode.
    DiscardLast,
    /// The session is over.
    Stop,
}

/// Durations (ns) and the number of episodes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LifecycleConfig {
    pub countdown_ns: u64,
    pub time_limit_ns: u64,
    pub reset_ns: u64,
    /// Episodes to keep before the session stops.
    pub episodes: u32,
}

/// Where the session stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    Countdown { until_ns: u64 },
    Recording { since_ns: u64, until_ns: u64 },
    Reset { until_ns: u64 },
    Stopped,
}

/// The state machine.
#[derive(Clone, Debug)]
pub struct Lifecycle {
    config: LifecycleConfig,
    phase: Phase,
    kept: u32,
    mark: Option<bool>,
}

impl Lifecycle {
    /// A session starting at `now_ns` with a countdown; the first action is
    /// [`LifecycleAction::PrepareScene`].
    pub fn start(config: LifecycleConfig, now_ns: u64) -> (Self, Vec<LifecycleAction>) {
        let mut l = Self {
            config,
            phase: Phase::Stopped,
            kept: 0,
            mark: None,
        };
        if config.episodes == 0 {
            return (l, vec![LifecycleAction::Stop]);
        }
        let mut actions = Vec::new();
        l.countdown(now_ns, &mut actions);
        (l, actions)
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Episodes kept so far.
    pub fn kept(&self) -> u32 {
        self.kept
    }

    /// Whether the current tick is recorded.
    pub fn recording(&self) -> bool {
        matches!(self.phase, Phase::Recording { .. })
    }

    /// The operator's mark of the episode being recorded.
    pub fn mark(&self) -> Option<bool> {
        self.mark
    }

    fn countdown(&mut self, now: u64, out: &mut Vec<LifecycleAction>) {
        out.push(LifecycleAction::PrepareScene);
        self.phase = Phase::Countdown {
            until_ns: now + self.config.countdown_ns,
        };
    }

    fn finish(&mut self, now: u64, out: &mut Vec<LifecycleAction>) {
        out.push(LifecycleAction::FinishEpisode { success: self.mark });
        self.kept += 1;
        if self.kept >= self.config.episodes {
            out.push(LifecycleAction::Stop);
            self.phase = Phase::Stopped;
        } else {
            self.phase = Phase::Reset {
                until_ns: now + self.config.reset_ns,
            };
        }
    }

    /// Applies `events` (in order) at `now_ns`, then the phase deadlines.
    pub fn update(&mut self, now_ns: u64, events: &[LifecycleEvent]) -> Vec<LifecycleAction> {
        use LifecycleEvent as E;
        let mut out = Vec::new();
        for &e in events {
            match (self.phase, e) {
                (Phase::Stopped, _) => break,
                (Phase::Recording { .. }, E::Stop) => {
                    out.push(LifecycleAction::FinishEpisode { success: self.mark });
                    self.kept += 1;
                    out.push(LifecycleAction::Stop);
                    self.phase = Phase::Stopped;
                }
                (_, E::Stop) => {
                    out.push(LifecycleAction::Stop);
                    self.phase = Phase::Stopped;
                }
                (Phase::Recording { .. }, E::Next | E::LeaderDone) => self.finish(now_ns, &mut out),
                (Phase::Recording { .. }, E::ReRecord) => {
                    out.push(LifecycleAction::DiscardRecording);
                    self.countdown(now_ns, &mut out);
                }
                (Phase::Recording { .. }, E::MarkSuccess) => self.mark = Some(true),
                (Phase::Recording { .. }, E::MarkFailure) => self.mark = Some(false),
                (Phase::Countdown { .. }, E::Next) => {
                    self.phase = Phase::Countdown { until_ns: now_ns }
                }
                (Phase::Reset { .. }, E::Next) => self.countdown(now_ns, &mut out),
                (Phase::Countdown { .. } | Phase::Reset { .. }, E::ReRecord) if self.kept > 0 => {
                    out.push(LifecycleAction::DiscardLast);
                    self.kept -= 1;
                    self.countdown(now_ns, &mut out);
                }
                _ => {}
            }
        }
        loop {
            match self.phase {
                Phase::Countdown { until_ns } if now_ns >= until_ns => {
                    out.push(LifecycleAction::StartRecording { slot: self.kept });
                    self.mark = None;
                    self.phase = Phase::Recording {
                        since_ns: now_ns,
                        until_ns: now_ns + self.config.time_limit_ns,
                    };
                }
                Phase::Recording { until_ns, .. } if now_ns >= until_ns => {
                    self.finish(now_ns, &mut out)
                }
                Phase::Reset { until_ns } if now_ns >= until_ns => self.countdown(now_ns, &mut out),
                _ => break,
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::LifecycleAction as A;
    use super::LifecycleEvent as E;
    use super::*;

    const S: u64 = 1_000_000_000;

    fn config() -> LifecycleConfig {
        LifecycleConfig {
            countdown_ns: 3 * S,
            time_limit_ns: 10 * S,
            reset_ns: 5 * S,
            episodes: 2,
        }
    }

    #[test]
    fn countdown_record_time_limit_reset_and_stop_after_n() {
        let (mut l, a) = Lifecycle::start(config(), 0);
        assert_eq!(a, [A::PrepareScene]);
        assert!(l.update(2 * S, &[]).is_empty());
        assert_eq!(l.update(3 * S, &[]), [A::StartRecording { slot: 0 }]);
        assert!(l.recording());
        assert_eq!(l.update(6 * S, &[E::MarkSuccess]), []);
        assert_eq!(
            l.update(13 * S, &[]),
            [A::FinishEpisode {
                success: Some(true)
            }]
        );
        assert_eq!(l.phase(), Phase::Reset { until_ns: 18 * S });
        assert_eq!(l.update(18 * S, &[]), [A::PrepareScene]);
        assert_eq!(l.update(21 * S, &[]), [A::StartRecording { slot: 1 }]);
        assert_eq!(
            l.update(22 * S, &[E::LeaderDone]),
            [A::FinishEpisode { success: None }, A::Stop]
        );
        assert_eq!(l.phase(), Phase::Stopped);
        assert!(l.update(30 * S, &[E::Next]).is_empty());
    }

    #[test]
    fn re_record_discards_current_or_last() {
        let (mut l, _) = Lifecycle::start(config(), 0);
        l.update(3 * S, &[]);
        assert_eq!(
            l.update(4 * S, &[E::ReRecord]),
            [A::DiscardRecording, A::PrepareScene]
        );
        assert_eq!(l.kept(), 0);
        assert_eq!(l.update(4 * S, &[E::Next]), [A::StartRecording { slot: 0 }]);
        l.update(5 * S, &[E::Next]);
        assert_eq!(l.kept(), 1);
        assert_eq!(
            l.update(6 * S, &[E::ReRecord]),
            [A::DiscardLast, A::PrepareScene]
        );
        assert_eq!(l.kept(), 0);
        // Zero-length phases cascade within one update.
        let cfg = LifecycleConfig {
            countdown_ns: 0,
            reset_ns: 0,
            ..config()
        };
        let (mut l, _) = Lifecycle::start(cfg, 0);
        assert_eq!(l.update(0, &[]), [A::StartRecording { slot: 0 }]);
        assert_eq!(
            l.update(S, &[E::Next]),
            [
                A::FinishEpisode { success: None },
                A::PrepareScene,
                A::StartRecording { slot: 1 }
            ]
        );
    }
}
