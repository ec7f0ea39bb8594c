//! [`DynamixelArm`]: one ALOHA arm (seven joints, shadow servos included) on one bus,
//! implementing [`crate::station::arm::Arm`].
//!
//! Shadow convention (ALOHA2 / Interbotix): the shoulder and elbow have a second motor
//! (IDs 3 and 5) whose Secondary ID is the primary's ID (2 and 4) and whose Drive Mode runs
//! it reversed; every write to the primary ID — goal positions in the sync write included —
//! is executed by both motors, only the primary replies. The driver writes the shadows' own
//! EEPROM by their own IDs at setup, reads them (so a dead shadow is noticed) but never
//! addresses their goals separately.

use serial2::SerialPort;

use super::bus::Bus;
use super::control_table::{self as ct, PRESENT_BLOCK_ADDRESS, PRESENT_BLOCK_LEN};
use super::error::DxlError;
use super::packet::BROADCAST_ID;
use super::rig::{ArmConfig, FailurePolicy, JointMode};
use crate::station::arm::{Arm, ArmError, FailSafeAction, JOINTS, JointState};

/// What the arm did to stay safe after a failure.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SafetyOutcome {
    /// Every joint was commanded to its present position (read afresh where possible).
    Held,
    /// Torque was switched off on every reachable servo (broadcast).
    TorqueOff,
    /// The safety action itself could not be sent.
    Failed(String),
}

/// An arm of Dynamixel X-series servos.
pub struct DynamixelArm {
    config: ArmConfig,
    bus: Bus,
    /// All servo IDs (joints and shadows), the order of the sync read.
    ids: Vec<u8>,
    /// Position of each joint's primary servo in `ids`.
    joint_slot: [usize; JOINTS],
    /// Present positions (ticks) of the joints' primaries from the last good read.
    last_present: Option<[i32; JOINTS]>,
    last_safety: Option<SafetyOutcome>,
}

impl std::fmt::Debug for DynamixelArm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DynamixelArm")
            .field("name", &self.config.name)
            .field("ids", &self.ids)
            .finish_non_exhaustive()
    }
}

impl DynamixelArm {
    /// Opens the arm's serial port and sets the servos up (see [`Self::with_bus`]).
    pub fn connect(config: &ArmConfig) -> Result<Self, ArmError> {
        let bus = Bus::open(&config.port, config.baud, config.bus).map_err(|e| {
            ArmError::Communication {
                arm: config.name.clone(),
                message: e.to_string(),
            }
        })?;
        Self::with_bus(config, bus)
    }

    /// Uses an already opened port (e.g. from [`super::EmulatedBus::start`]).
    pub fn with_port(config: &ArmConfig, port: SerialPort) -> Result<Self, ArmError> {
        Self::with_bus(
            config,
            Bus::from_port(port, config.port.clone(), config.bus),
        )
    }

    /// Sets the servos up on `bus`: pings every servo, switches torque off, writes Return
    /// Delay Time 0, Operating Mode (3 or 5), Current Limit and the shadows' Secondary ID and
    /// Drive Mode (EEPROM, each only where it differs), Profile Velocity and, in mode 5, Goal
    /// Current = Current Limit. Torque is left off.
    pub fn with_bus(config: &ArmConfig, bus: Bus) -> Result<Self, ArmError> {
        let ids = config.servo_ids();
        let joint_slot = std::array::from_fn(|i| {
            ids.iter()
                .position(|&id| id == config.joints[i].id)
                .expect("joint ids are in servo_ids")
        });
        let mut arm = Self {
            config: config.clone(),
            bus,
            ids,
            joint_slot,
            last_present: None,
            last_safety: None,
        };
        arm.setup().map_err(|e| arm.comm_error(&e, None))?;
        Ok(arm)
    }

    fn setup(&mut self) -> Result<(), DxlError> {
        for &id in &self.ids {
            self.bus.ping(id)?;
        }
        for id in self.ids.clone() {
            self.bus.write_field(id, ct::TORQUE_ENABLE, 0)?;
            // Factory default 250 (500 µs) per servo would add 4.5 ms to a nine-servo read.
            self.ensure(id, ct::RETURN_DELAY_TIME, 0)?;
        }
        for j in self.config.joints.clone() {
            let mode = u32::from(j.mode.operating_mode().value());
            let mut motors = vec![j.id];
            if let Some(shadow) = j.shadow_id {
                self.ensure(shadow, ct::SECONDARY_ID, u32::from(j.id))?;
                let drive = self.bus.read_field(shadow, ct::DRIVE_MODE)?;
                let drive = (drive & !1) | u32::from(j.shadow_reverse);
                self.ensure(shadow, ct::DRIVE_MODE, drive)?;
                motors.push(shadow);
            }
            for id in motors {
                self.ensure(id, ct::OPERATING_MODE, mode)?;
                if let Some(limit) = j.current_limit {
                    self.ensure(id, ct::CURRENT_LIMIT, u32::from(limit))?;
                }
                if let Some(v) = j.profile_velocity {
                    self.bus.write_field(id, ct::PROFILE_VELOCITY, v)?;
                }
            }
            if j.mode == JointMode::CurrentBasedPosition {
                // Goal Current bounds the grip force in mode 5: use the whole limit.
                let limit = self.bus.read_field(j.id, ct::CURRENT_LIMIT)?;
                self.bus.write_field(j.id, ct::GOAL_CURRENT, limit)?;
            }
        }
        Ok(())
    }

    /// Writes a field only if it differs (EEPROM has a limited number of write cycles).
    fn ensure(&mut self, id: u8, field: ct::Field, value: u32) -> Result<(), DxlError> {
        if self.bus.read_field(id, field)? != value {
            self.bus.write_field(id, field, value)?;
        }
        Ok(())
    }

    /// The arm's configuration.
    pub fn config(&self) -> &ArmConfig {
        &self.config
    }

    /// The underlying bus (for diagnostics: stats, rebooting a servo).
    pub fn bus_mut(&mut self) -> &mut Bus {
        &mut self.bus
    }

    /// What the last failure's safety action did (`None` if nothing failed yet).
    pub fn last_safety_action(&self) -> Option<&SafetyOutcome> {
        self.last_safety.as_ref()
    }

    /// Joint targets converted to Goal Position ticks, clamped into the rig's limits;
    /// `Err` names the first non-finite target.
    pub fn goal_ticks(&self, target: &[f64; JOINTS]) -> Result<[i32; JOINTS], String> {
        let mut ticks = [0; JOINTS];
        for (i, j) in self.config.joints.iter().enumerate() {
            if !target[i].is_finite() {
                return Err(format!(
                    "non-finite target {} for joint {}",
                    target[i], j.name
                ));
            }
            let q = target[i].clamp(j.lower, j.upper);
            ticks[i] = j.calibration.radians_to_ticks(q);
        }
        Ok(ticks)
    }

    /// "4 (elbow), 5 (elbow shadow)".
    fn describe_ids(&self, ids: &[u8]) -> String {
        let names: Vec<String> = ids
            .iter()
            .map(|&id| {
                let joint = self.config.joints.iter().find_map(|j| {
                    if j.id == id {
                        Some(j.name.clone())
                    } else if j.shadow_id == Some(id) {
                        Some(format!("{} shadow", j.name))
                    } else {
                        None
                    }
                });
                match joint {
                    Some(n) => format!("{id} ({n})"),
                    None => id.to_string(),
                }
            })
            .collect();
        names.join(", ")
    }

    fn comm_error(&self, e: &DxlError, safety: Option<&SafetyOutcome>) -> ArmError {
        let mut message = e.to_string();
        let ids = e.ids();
        if !ids.is_empty() {
            message.push_str(&format!("; servo(s) {}", self.describe_ids(&ids)));
        }
        match safety {
            Some(SafetyOutcome::Held) => message.push_str("; arm held at its present position"),
            Some(SafetyOutcome::TorqueOff) => message.push_str("; torque switched off"),
            Some(SafetyOutcome::Failed(why)) => {
                message.push_str(&format!("; SAFETY ACTION FAILED: {why}"))
            }
            None => {}
        }
        let arm = self.config.name.clone();
        match e {
            DxlError::Status { .. } => ArmError::Fault { arm, message },
            _ => ArmError::Communication { arm, message },
        }
    }

    /// Applies the failure policy. Hold: every joint's goal := its present position, read
    /// afresh from the primaries that still answer (the `unreachable` ones, and all if that
    /// read fails, use the last good read, which lags by the failed attempts); the goal is
    /// sent to unreachable primaries too, so a living shadow behind a dead primary holds.
    /// If the arm was never read, torque off instead. Torque off: one broadcast write.
    fn make_safe(&mut self, unreachable: &[u8]) -> SafetyOutcome {
        let outcome = match (self.config.failure_policy, self.last_present) {
            (FailurePolicy::Hold, Some(last)) => {
                let present = self.fresh_present(unreachable).unwrap_or(last);
                let values: Vec<(u8, u32)> = self
                    .config
                    .joints
                    .iter()
                    .zip(present)
                    .map(|(j, t)| (j.id, t as u32))
                    .collect();
                match self.bus.sync_write_field(ct::GOAL_POSITION, &values) {
                    Ok(()) => SafetyOutcome::Held,
                    Err(e) => SafetyOutcome::Failed(e.to_string()),
                }
            }
            _ => match self.bus.write_field(BROADCAST_ID, ct::TORQUE_ENABLE, 0) {
                Ok(()) => SafetyOutcome::TorqueOff,
                Err(e) => SafetyOutcome::Failed(e.to_string()),
            },
        };
        self.last_safety = Some(outcome.clone());
        outcome
    }

    /// Present positions of the joints, read now from the reachable primaries (the
    /// unreachable keep their last good value); `None` if that read fails too.
    fn fresh_present(&mut self, unreachable: &[u8]) -> Option<[i32; JOINTS]> {
        let mut present = self.last_present?;
        let slots: Vec<(usize, u8)> = self
            .config
            .joints
            .iter()
            .enumerate()
            .filter(|(_, j)| !unreachable.contains(&j.id))
            .map(|(i, j)| (i, j.id))
            .collect();
        let ids: Vec<u8> = slots.iter().map(|(_, id)| *id).collect();
        if ids.is_empty() {
            return Some(present);
        }
        let data = self
            .bus
            .sync_read(
                &ids,
                ct::PRESENT_POSITION.address,
                ct::PRESENT_POSITION.size,
            )
            .ok()?;
        for ((i, _), d) in slots.iter().zip(data) {
            present[*i] = i32::from_le_bytes([d[0], d[1], d[2], d[3]]);
        }
        Some(present)
    }

    fn fail(&mut self, e: DxlError) -> ArmError {
        let unreachable = match &e {
            DxlError::NoReply { missing, .. } => missing.clone(),
            _ => Vec::new(),
        };
        let outcome = self.make_safe(&unreachable);
        self.comm_error(&e, Some(&outcome))
    }

    /// Reads Hardware Error Status of the alerted servos into a fault.
    fn hardware_fault(&mut self, alerted: Vec<u8>) -> ArmError {
        let mut parts = Vec::new();
        for id in alerted {
            let what = match self.bus.read_field(id, ct::HARDWARE_ERROR_STATUS) {
                Ok(bits) => ct::describe_hardware_error(bits as u8),
                Err(e) => format!("hardware alert (status unreadable: {e})"),
            };
            parts.push(format!("servo {}: {what}", self.describe_ids(&[id])));
        }
        let outcome = self.make_safe(&[]);
        let mut message = format!(
            "{}; the servo switched its torque off (reboot it to clear)",
            parts.join("; ")
        );
        if let SafetyOutcome::Failed(why) = outcome {
            message.push_str(&format!("; SAFETY ACTION FAILED: {why}"));
        }
        ArmError::Fault {
            arm: self.config.name.clone(),
            message,
        }
    }
}

impl Arm for DynamixelArm {
    fn name(&self) -> &str {
        &self.config.name
    }

    /// One sync read of Present Current, Velocity and Position (addresses 126..136) of all
    /// servos, shadows included.
    fn read_state(&mut self) -> Result<JointState, ArmError> {
        let ids = self.ids.clone();
        let data = match self
            .bus
            .sync_read(&ids, PRESENT_BLOCK_ADDRESS, PRESENT_BLOCK_LEN)
        {
            Ok(d) => d,
            Err(e) => return Err(self.fail(e)),
        };
        if !self.bus.alerts().is_empty() {
            let alerted = self.bus.alerts().to_vec();
            return Err(self.hardware_fault(alerted));
        }
        let mut state = JointState::default();
        let mut present = [0i32; JOINTS];
        for (i, j) in self.config.joints.iter().enumerate() {
            let d = &data[self.joint_slot[i]];
            let current = i16::from_le_bytes([d[0], d[1]]);
            let velocity = i32::from_le_bytes([d[2], d[3], d[4], d[5]]);
            let position = i32::from_le_bytes([d[6], d[7], d[8], d[9]]);
            present[i] = position;
            state.position[i] = j.calibration.ticks_to_radians(position);
            state.velocity[i] = j.calibration.velocity_to_rad_s(velocity);
            state.effort[i] = j.calibration.current_to_amps(current);
        }
        self.last_present = Some(present);
        Ok(state)
    }

    /// One sync write of Goal Position to the joints' primary servos (shadows follow via
    /// their Secondary ID). Targets outside the rig's limits are clamped to them; a
    /// non-finite target refuses the whole command (nothing is sent).
    fn command(&mut self, target: &[f64; JOINTS]) -> Result<(), ArmError> {
        let ticks = self.goal_ticks(target).map_err(|message| ArmError::Fault {
            arm: self.config.name.clone(),
            message,
        })?;
        let values: Vec<(u8, u32)> = self
            .config
            .joints
            .iter()
            .zip(ticks)
            .map(|(j, t)| (j.id, t as u32))
            .collect();
        self.bus
            .sync_write_field(ct::GOAL_POSITION, &values)
            .map_err(|e| self.fail(e))
    }

    /// Sync-writes Torque Enable to every servo and reads it back.
    fn set_torque(&mut self, on: bool) -> Result<(), ArmError> {
        let values: Vec<(u8, u32)> = self.ids.iter().map(|&id| (id, u32::from(on))).collect();
        if let Err(e) = self.bus.sync_write_field(ct::TORQUE_ENABLE, &values) {
            return Err(self.fail(e));
        }
        let ids = self.ids.clone();
        let readback = match self.bus.sync_read(&ids, ct::TORQUE_ENABLE.address, 1) {
            Ok(r) => r,
            Err(e) => return Err(self.fail(e)),
        };
        let wrong: Vec<u8> = ids
            .iter()
            .zip(&readback)
            .filter(|(_, d)| d[0] != u8::from(on))
            .map(|(id, _)| *id)
            .collect();
        if !wrong.is_empty() {
            let outcome = self.make_safe(&[]);
            return Err(ArmError::Fault {
                arm: self.config.name.clone(),
                message: format!(
                    "servo(s) {} did not switch torque {} (hardware error?); safety: {outcome:?}",
                    self.describe_ids(&wrong),
                    if on { "on" } else { "off" }
                ),
            });
        }
        Ok(())
    }

    /// The rig's failure policy, applied now as after a bus failure: hold (every goal := the
    /// present position, read afresh where possible; torque off if the arm was never read)
    /// or torque off.
    fn fail_safe(&mut self) -> Result<FailSafeAction, ArmError> {
        match self.make_safe(&[]) {
            SafetyOutcome::Held => Ok(FailSafeAction::Held),
            SafetyOutcome::TorqueOff => Ok(FailSafeAction::TorqueOff),
            SafetyOutcome::Failed(why) => Err(ArmError::Communication {
                arm: self.config.name.clone(),
                message: format!("failure action failed: {why}"),
            }),
        }
    }
}
