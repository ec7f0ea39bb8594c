//! Terminal keyboard teleoperation: stdin in raw mode (libc termios, no extra crate), one
//! byte per key press; auto-repeat keeps a motion key active.
//!
//! | keys | action |
//! |---|---|
//! | `w`/`s`, `a`/`d`, `r`/`f` | tool ±x, ±y, ±z (base frame) |
//! | `u`/`o`, `i`/`k`, `j`/`l` | tool roll ±, pitch ±, yaw ± |
//! | `v` / `c` | gripper open / close |
//! | `N` | next: end the episode (or the countdown/reset) now |
//! | `R` | re-record: discard the current (or just finished) episode |
//! | `S` / `F` | mark the episode a success / failure |
//! | `Q`, Esc, Ctrl-C | stop the session |

use crossbeam_channel::{Receiver, unbounded};
use nalgebra::Vector3;

use super::LeaderError;
use super::cartesian::{CartesianCommand, CartesianSource};
use crate::lifecycle::{EventSource, LifecycleEvent};

/// Tool speed of a held key (m/s).
pub const LINEAR_SPEED: f64 = 0.05;
/// Tool angular speed of a held key (rad/s).
pub const ANGULAR_SPEED: f64 = 0.5;
/// Ticks a key press stays active (covers the terminal's auto-repeat interval).
pub const HOLD_TICKS: u32 = 10;

/// What one key does.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum KeyAction {
    /// Move along/about an axis: index 0..3 linear x, y, z; 3..6 angular x, y, z; sign ±1.
    Move { axis: usize, sign: f64 },
    /// Gripper open (`true`) or close.
    Gripper(bool),
    /// A lifecycle event.
    Lifecycle(LifecycleEvent),
}

/// The key map (see the module table); `None` for unused keys.
pub fn map_key(byte: u8) -> Option<KeyAction> {
    use KeyAction::*;
    use LifecycleEvent as E;
    let mv = |axis, sign| Some(Move { axis, sign });
    match byte {
        b'w' => mv(0, 1.0),
        b's' => mv(0, -1.0),
        b'a' => mv(1, 1.0),
        b'd' => mv(1, -1.0),
        b'r' => mv(2, 1.0),
        b'f' => mv(2, -1.0),
        b'u' => mv(3, 1.0),
        b'o' => mv(3, -1.0),
        b'i' => mv(4, 1.0),
        b'k' => mv(4, -1.0),
        b'j' => mv(5, 1.0),
        b'l' => mv(5, -1.0),
        b'v' => Some(Gripper(true)),
        b'c' => Some(Gripper(false)),
        b'N' => Some(Lifecycle(E::Next)),
        b'R' => Some(Lifecycle(E::ReRecord)),
        b'S' => Some(Lifecycle(E::MarkSuccess)),
        b'F' => Some(Lifecycle(E::MarkFailure)),
        b'Q' | 0x1b | 0x03 => Some(Lifecycle(E::Stop)),
        _ => None,
    }
}

/// Key presses (bytes) → Cartesian commands and lifecycle events.
pub struct KeyboardSource {
    keys: Receiver<u8>,
    active: [(f64, u32); 6],
    _terminal: Option<RawTerminal>,
}

impl KeyboardSource {
    /// A source fed by `keys` (tests, or any byte stream).
    pub fn from_keys(keys: Receiver<u8>) -> Self {
        Self {
            keys,
            active: [(0.0, 0); 6],
            _terminal: None,
        }
    }

    /// Puts the controlling terminal's stdin into raw mode (restored when dropped) and reads
    /// key presses on a background thread.
    pub fn terminal() -> Result<Self, LeaderError> {
        let terminal = RawTerminal::enter()?;
        let (tx, rx) = unbounded();
        std::thread::Builder::new()
            .name("keyboard".into())
            .spawn(move || {
                use std::io::Read;
                let mut stdin = std::io::stdin();
                let mut b = [0u8; 1];
                while let Ok(1) = stdin.read(&mut b) {
                    if tx.send(b[0]).is_err() {
                        break;
                    }
                }
            })
            .map_err(|e| device(e.to_string()))?;
        let mut s = Self::from_keys(rx);
        s._terminal = Some(terminal);
        Ok(s)
    }

    fn drain(&mut self) -> (Option<bool>, Vec<LifecycleEvent>) {
        let mut gripper = None;
        let mut events = Vec::new();
        while let Ok(b) = self.keys.try_recv() {
            match map_key(b) {
                Some(KeyAction::Move { axis, sign }) => self.active[axis] = (sign, HOLD_TICKS),
                Some(KeyAction::Gripper(open)) => gripper = Some(open),
                Some(KeyAction::Lifecycle(e)) => events.push(e),
                None => {}
            }
        }
        (gripper, events)
    }
}

fn device(message: String) -> LeaderError {
    LeaderError::Device {
        leader: "keyboard".into(),
        message,
    }
}

impl CartesianSource for KeyboardSource {
    fn name(&self) -> &str {
        "keyboard"
    }
    fn poll(&mut self) -> Result<(CartesianCommand, Vec<LifecycleEvent>), LeaderError> {
        let (gripper, events) = self.drain();
        let mut v = [0.0; 6];
        for (i, (sign, ticks)) in self.active.iter_mut().enumerate() {
            if *ticks > 0 {
                v[i] = *sign;
                *ticks -= 1;
            }
        }
        let cmd = CartesianCommand {
            linear: Vector3::new(v[0], v[1], v[2]) * LINEAR_SPEED,
            angular: Vector3::new(v[3], v[4], v[5]) * ANGULAR_SPEED,
            gripper,
        };
        Ok((cmd, events))
    }
}

impl EventSource for KeyboardSource {
    fn poll_events(&mut self) -> Vec<LifecycleEvent> {
        self.drain().1
    }
}

/// Raw mode on stdin for as long as it lives.
struct RawTerminal {
    saved: libc::termios,
}

impl RawTerminal {
    fn enter() -> Result<Self, LeaderError> {
        // SAFETY: termios is plain data; tcgetattr/tcsetattr only read/write the struct and
        // the terminal attributes of fd 0.
        unsafe {
            if libc::isatty(0) != 1 {
                return Err(device(
                    "stdin is not a terminal (keyboard control needs an interactive terminal)"
                        .into(),
                ));
            }
            let mut t: libc::termios = std::mem::zeroed();
            if libc::tcgetattr(0, &mut t) != 0 {
                return Err(device(std::io::Error::last_os_error().to_string()));
            }
            let saved = t;
            libc::cfmakeraw(&mut t);
            // Keep output post-processing so that log lines still start at column 0.
            t.c_oflag |= libc::OPOST;
            if libc::tcsetattr(0, libc::TCSANOW, &t) != 0 {
                return Err(device(std::io::Error::last_os_error().to_string()));
            }
            Ok(Self { saved })
        }
    }
}

impl Drop for RawTerminal {
    fn drop(&mut self) {
        // SAFETY: restores the attributes saved in `enter`.
        unsafe {
            libc::tcsetattr(0, libc::TCSANOW, &self.saved);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn held_key_moves_for_hold_ticks_and_lifecycle_keys_pass_through() {
        let (tx, rx) = unbounded();
        let mut k = KeyboardSource::from_keys(rx);
        for b in [b'w', b'c', b'N', b'x'] {
            tx.send(b).unwrap();
        }
        let (cmd, ev) = CartesianSource::poll(&mut k).unwrap();
        assert_eq!(cmd.linear, Vector3::new(LINEAR_SPEED, 0.0, 0.0));
        assert_eq!(cmd.gripper, Some(false));
        assert_eq!(ev, vec![LifecycleEvent::Next]);
        for _ in 1..HOLD_TICKS {
            assert_eq!(
                CartesianSource::poll(&mut k).unwrap().0.linear.x,
                LINEAR_SPEED
            );
        }
        assert_eq!(CartesianSource::poll(&mut k).unwrap().0.linear.x, 0.0);
    }
}
