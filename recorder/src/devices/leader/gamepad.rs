//! Gamepad teleoperation with gilrs: sticks drive the tool, buttons the gripper and the
//! episode lifecycle. gilrs runs on its own thread (its context is not `Send`) and forwards
//! [`PadEvent`]s; tests feed those directly.
//!
//! | input | action |
//! |---|---|
//! | left stick x / y | tool −y / +x (base frame) |
//! | right stick y | tool +z |
//! | right stick x | tool yaw |
//! | D-pad up/down, left/right | tool pitch, roll |
//! | right / left trigger (RT, LT) | gripper close / open |
//! | A (South) | next · B (East) re-record · Y (North) success · X (West) failure |
//! | Start | stop the session |
//!
//! A disconnect zeroes every stick and D-pad value and pauses the leader: the tool holds
//! still, and no input moves it until the pad is back and a stick is moved again (gilrs keeps
//! no axis state across a reconnect, and a stale deflection must not carry the arm away).

use std::time::Duration;

use crossbeam_channel::{Receiver, unbounded};
use gilrs::{Axis, Button, EventType};
use nalgebra::Vector3;

use super::LeaderError;
use super::cartesian::{CartesianCommand, CartesianSource};
use crate::lifecycle::{EventSource, LifecycleEvent};

/// Tool speed at full stick deflection (m/s).
pub const LINEAR_SPEED: f64 = 0.08;
/// Tool angular speed at full deflection (rad/s).
pub const ANGULAR_SPEED: f64 = 0.8;
/// Stick values below this magnitude count as zero.
pub const DEADZONE: f32 = 0.12;

/// A gamepad input, already decoded from gilrs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PadEvent {
    Pressed(Button),
    Released(Button),
    Axis(Axis, f32),
    /// The pad went away (unplugged, out of range, battery).
    Disconnected,
    /// The pad is back.
    Connected,
}

/// Gamepad events → Cartesian commands and lifecycle events.
pub struct GamepadSource {
    events: Receiver<PadEvent>,
    axes: [f32; 4],
    dpad: [f32; 2],
    connected: bool,
}

impl GamepadSource {
    /// A source fed by decoded events (tests).
    pub fn from_events(events: Receiver<PadEvent>) -> Self {
        Self {
            events,
            axes: [0.0; 4],
            dpad: [0.0; 2],
            connected: true,
        }
    }

    /// Whether the pad is connected (the leader is paused while it is not).
    pub fn connected(&self) -> bool {
        self.connected
    }

    /// Opens gilrs on a background thread; fails when no gamepad is connected.
    pub fn open() -> Result<Self, LeaderError> {
        let (tx, rx) = unbounded();
        let (ready_tx, ready_rx) = crossbeam_channel::bounded(1);
        std::thread::Builder::new()
            .name("gamepad".into())
            .spawn(move || {
                let mut gilrs = match gilrs::Gilrs::new() {
                    Ok(g) => g,
                    Err(e) => {
                        let _ = ready_tx.send(Err(e.to_string()));
                        return;
                    }
                };
                if gilrs.gamepads().next().is_none() {
                    let _ = ready_tx.send(Err("no gamepad connected".to_string()));
                    return;
                }
                let _ = ready_tx.send(Ok(()));
                loop {
                    let Some(ev) = gilrs.next_event_blocking(Some(Duration::from_millis(100)))
                    else {
                        // Timeout (or a gilrs hiccup): wait again; a recorder that went away
                        // is noticed on the next send.
                        continue;
                    };
                    let pad = match ev.event {
                        EventType::ButtonPressed(b, _) => PadEvent::Pressed(b),
                        EventType::ButtonReleased(b, _) => PadEvent::Released(b),
                        EventType::AxisChanged(a, v, _) => PadEvent::Axis(a, v),
                        EventType::Disconnected => PadEvent::Disconnected,
                        EventType::Connected => PadEvent::Connected,
                        _ => continue,
                    };
                    if tx.send(pad).is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| device(e.to_string()))?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self::from_events(rx)),
            Ok(Err(m)) => Err(device(m)),
            Err(_) => Err(device("gamepad thread ended".into())),
        }
    }

    fn drain(&mut self) -> (Option<bool>, Vec<LifecycleEvent>) {
        use LifecycleEvent as E;
        let mut gripper = None;
        let mut events = Vec::new();
        while let Ok(ev) = self.events.try_recv() {
            match ev {
                PadEvent::Disconnected => {
                    self.connected = false;
                    self.axes = [0.0; 4];
                    self.dpad = [0.0; 2];
                }
                PadEvent::Connected => self.connected = true,
                _ if !self.connected => {}
                PadEvent::Axis(a, v) => {
                    let i = match a {
                        Axis::LeftStickX => 0,
                        Axis::LeftStickY => 1,
                        Axis::RightStickX => 2,
                        Axis::RightStickY => 3,
                        _ => continue,
                    };
                    // A non-finite value from a driver counts as a centred stick.
                    self.axes[i] = if !v.is_finite() || v.abs() < DEADZONE {
                        0.0
                    } else {
                        v.clamp(-1.0, 1.0)
                    };
                }
                PadEvent::Pressed(b) => match b {
                    Button::RightTrigger | Button::RightTrigger2 => gripper = Some(false),
                    Button::LeftTrigger | Button::LeftTrigger2 => gripper = Some(true),
                    Button::DPadUp => self.dpad[0] = 1.0,
                    Button::DPadDown => self.dpad[0] = -1.0,
                    Button::DPadRight => self.dpad[1] = 1.0,
                    Button::DPadLeft => self.dpad[1] = -1.0,
                    Button::South => events.push(E::Next),
                    Button::East => events.push(E::ReRecord),
                    Button::North => events.push(E::MarkSuccess),
                    Button::West => events.push(E::MarkFailure),
                    Button::Start => events.push(E::Stop),
                    _ => {}
                },
                PadEvent::Released(b) => match b {
                    Button::DPadUp | Button::DPadDown => self.dpad[0] = 0.0,
                    Button::DPadLeft | Button::DPadRight => self.dpad[1] = 0.0,
                    _ => {}
                },
            }
        }
        (gripper, events)
    }
}

fn device(message: String) -> LeaderError {
    LeaderError::Device {
        leader: "gamepad".into(),
        message,
    }
}

impl CartesianSource for GamepadSource {
    fn name(&self) -> &str {
        "gamepad"
    }
    fn poll(&mut self) -> Result<(CartesianCommand, Vec<LifecycleEvent>), LeaderError> {
        let (gripper, events) = self.drain();
        let [lx, ly, rx, ry] = self.axes.map(f64::from);
        let cmd = CartesianCommand {
            linear: Vector3::new(ly, -lx, ry) * LINEAR_SPEED,
            angular: Vector3::new(self.dpad[1] as f64, self.dpad[0] as f64, -rx) * ANGULAR_SPEED,
            gripper,
        };
        Ok((cmd, events))
    }
}

impl EventSource for GamepadSource {
    fn poll_events(&mut self) -> Vec<LifecycleEvent> {
        self.drain().1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sticks_buttons_and_deadzone() {
        let (tx, rx) = unbounded();
        let mut g = GamepadSource::from_events(rx);
        tx.send(PadEvent::Axis(Axis::LeftStickY, 1.0)).unwrap();
        tx.send(PadEvent::Axis(Axis::RightStickY, 0.05)).unwrap();
        tx.send(PadEvent::Pressed(Button::RightTrigger)).unwrap();
        tx.send(PadEvent::Pressed(Button::East)).unwrap();
        let (cmd, ev) = CartesianSource::poll(&mut g).unwrap();
        assert_eq!(cmd.linear, Vector3::new(LINEAR_SPEED, 0.0, 0.0));
        assert_eq!(cmd.gripper, Some(false));
        assert_eq!(ev, vec![LifecycleEvent::ReRecord]);
        // Axes hold their value until changed.
        assert_eq!(
            CartesianSource::poll(&mut g).unwrap().0.linear.x,
            LINEAR_SPEED
        );
    }

    /// A disconnect stops the tool at once, input while disconnected is ignored, and after
    /// the reconnect the old deflection does not come back: only a new stick move drives.
    #[test]
    fn a_disconnect_zeroes_the_motion_and_pauses_the_leader() {
        let (tx, rx) = unbounded();
        let mut g = GamepadSource::from_events(rx);
        tx.send(PadEvent::Axis(Axis::LeftStickY, 1.0)).unwrap();
        tx.send(PadEvent::Pressed(Button::DPadUp)).unwrap();
        let (cmd, _) = CartesianSource::poll(&mut g).unwrap();
        assert!(cmd.linear.x > 0.0 && cmd.angular.y > 0.0);
        tx.send(PadEvent::Disconnected).unwrap();
        tx.send(PadEvent::Axis(Axis::RightStickY, 1.0)).unwrap();
        let (cmd, _) = CartesianSource::poll(&mut g).unwrap();
        assert!(!g.connected());
        assert_eq!(
            (cmd.linear, cmd.angular),
            (Vector3::zeros(), Vector3::zeros())
        );
        tx.send(PadEvent::Connected).unwrap();
        let (cmd, _) = CartesianSource::poll(&mut g).unwrap();
        assert!(g.connected());
        assert_eq!(
            (cmd.linear, cmd.angular),
            (Vector3::zeros(), Vector3::zeros())
        );
        tx.send(PadEvent::Axis(Axis::RightStickY, 0.5)).unwrap();
        let (cmd, _) = CartesianSource::poll(&mut g).unwrap();
        assert_eq!(cmd.linear, Vector3::new(0.0, 0.0, 0.5 * LINEAR_SPEED));
        // A driver's NaN is a centred stick, not a command.
        tx.send(PadEvent::Axis(Axis::RightStickY, f32::NAN))
            .unwrap();
        let (cmd, _) = CartesianSource::poll(&mut g).unwrap();
        assert_eq!(cmd.linear, Vector3::zeros());
    }
}
