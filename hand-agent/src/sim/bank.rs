//! A bank of simulated HLS servos: the control table of each servo, the physics of the joint it
//! drives, and the objects in the world that block joints. It speaks bytes: feed it instruction
//! bytes and it returns the status bytes real servos would send. The in-memory bus and the pty
//! emulator both use it, so the two backends differ only in how the bytes travel.
//!
//! Time is injected: [`ServoBank::advance_to`] steps the physics in fixed 1 ms steps up to the
//! time the caller gives (virtual time for the in-memory bus, wall-clock time for the emulator).

use tasks::{HandSpec, JOINT_COUNT};

use super::diagnosis::JointObs;
use super::physics::{Barrier, BarrierKind, Command, JointPhysics, Load, ServoModel};
use super::world::ObjectWorld;
use feetech::codec::{inst, Frame, FrameDecoder, Instruction, BROADCAST};
use feetech::model::HL3915;
use feetech::table::{addr, encode_sign_magnitude, u16_le, Faults};

/// Physics step.
pub const STEP_S: f64 = 0.001;

/// How a simulated hand is built: geometry from its hand spec plus the world's truth.
#[derive(Debug, Clone)]
pub struct SimHandParams {
    pub first_id: u8,
    pub counts_per_mm: f64,
    pub directions: [i8; JOINT_COUNT],
    pub travel_mm: [f64; JOINT_COUNT],
    /// Raw servo count at each joint's 0 mm stop (the hand's true calibration).
    pub raw_zero: [i32; JOINT_COUNT],
    /// Joint positions at power-up.
    pub initial_mm: [f64; JOINT_COUNT],
    /// Coulomb friction per joint as a fraction of stall force.
    pub friction_fraction: [f64; JOINT_COUNT],
    pub model: ServoModel,
}

impl SimHandParams {
    /// A simulated copy of the hand `spec` describes, whose true zeros are `raw_zero`.
    pub fn from_spec(spec: &HandSpec, raw_zero: [i32; JOINT_COUNT]) -> Self {
        SimHandParams {
            first_id: spec.first_id,
            counts_per_mm: spec.counts_per_mm,
            directions: std::array::from_fn(|j| spec.joints[j].direction),
            travel_mm: std::array::from_fn(|j| spec.joints[j].travel_mm),
            raw_zero,
            // Somewhere inside travel, as a hand is found after power-up.
            initial_mm: [30.0, 20.0, 24.0, 12.0, 28.0, 22.0, 18.0],
            // Horizontal joints slide on dovetails; the z joint also lifts the aux gripper.
            friction_fraction: [0.12, 0.12, 0.12, 0.38, 0.12, 0.12, 0.12],
            model: ServoModel::hl3915(spec.rack_force_n(), spec.no_load_speed_mm_s),
        }
    }
}

/// One simulated servo: its control table and its joint.
#[derive(Debug, Clone)]
pub struct SimServo {
    pub regs: [u8; addr::TABLE_SIZE],
    pub joint: JointPhysics,
    pub raw_zero: i32,
    pub direction: i8,
    pub counts_per_mm: f64,
    pub objects: Vec<Barrier>,
    /// Does not answer at all (a broken wire, a dead servo).
    pub silent: bool,
    /// Status bits forced on (fault injection: e.g. an input-voltage error).
    pub injected: u8,
    /// How many writes touched the goal position (to check that a faulted servo gets none).
    pub goal_writes: u64,
    /// Present-position sensor noise: each read is off by a uniform whole count in
    /// [-n, n] (a magnetic encoder's last-bit jitter), seeded.
    pub sensor_noise_counts: u8,
    sensor_state: u64,
    temperature_c: f64,
}

fn put16(regs: &mut [u8], a: u8, v: u16) {
    regs[a as usize..a as usize + 2].copy_from_slice(&v.to_le_bytes());
}

/// Registers a WRITE may change (the rest are read-only or not emulated).
fn writable(a: usize) -> bool {
    matches!(a, 5..=7 | 9..=13 | 16..=17 | 33 | 40..=49 | 55)
}

impl SimServo {
    fn new(id: u8, p: &SimHandParams, j: usize) -> Self {
        let mut regs = [0u8; addr::TABLE_SIZE];
        put16(&mut regs, addr::MODEL, HL3915.number);
        regs[addr::ID as usize] = id;
        regs[addr::BAUD as usize] = 0;
        regs[addr::RETURN_DELAY as usize] = 0;
        put16(&mut regs, addr::MAX_ANGLE, 4095);
        regs[addr::MAX_TEMPERATURE as usize] = 70;
        put16(&mut regs, addr::MAX_TORQUE, 1000);
        // Torque limit resets to 1000 at power-up (SRAM); the driver must lower it.
        put16(&mut regs, addr::TORQUE_LIMIT, 1000);
        regs[addr::VOLTAGE as usize] = 120;
        let stall = p.model.stall_force_n;
        let mut servo = SimServo {
            regs,
            joint: JointPhysics::new(
                p.model.clone(),
                p.travel_mm[j],
                p.friction_fraction[j] * stall,
                p.initial_mm[j],
            ),
            raw_zero: p.raw_zero[j],
            direction: p.directions[j],
            counts_per_mm: p.counts_per_mm,
            objects: vec![],
            silent: false,
            injected: 0,
            goal_writes: 0,
            sensor_noise_counts: 0,
            sensor_state: 0,
            temperature_c: 28.0,
        };
        // The goal register holds whatever it held before power-down (mid-travel here), not the
        // present position: a driver that enables torque without writing it sees the joint snap.
        let stale = servo.mm_to_raw(p.travel_mm[j] / 2.0);
        put16(
            &mut servo.regs,
            addr::GOAL_POSITION,
            encode_sign_magnitude(stale, 15),
        );
        servo.refresh();
        servo
    }

    pub fn id(&self) -> u8 {
        self.regs[addr::ID as usize]
    }

    fn mm_to_raw(&self, mm: f64) -> i32 {
        self.raw_zero + (f64::from(self.direction) * mm * self.counts_per_mm).round() as i32
    }

    fn raw_to_mm(&self, raw: i32) -> f64 {
        f64::from(self.direction) * f64::from(raw - self.raw_zero) / self.counts_per_mm
    }

    fn reg16(&self, a: u8) -> u16 {
        u16_le(&self.regs[a as usize..])
    }

    fn signed(&self, a: u8) -> i32 {
        feetech::table::decode_sign_magnitude(self.reg16(a), 15)
    }

    fn command(&self) -> Command {
        let cap = self
            .reg16(addr::GOAL_TORQUE)
            .min(self.reg16(addr::TORQUE_LIMIT))
            .min(self.reg16(addr::MAX_TORQUE));
        let cps = self.counts_per_mm;
        Command {
            torque_enabled: self.regs[addr::TORQUE_ENABLE as usize] != 0,
            goal_mm: self.raw_to_mm(self.signed(addr::GOAL_POSITION)),
            effort_fraction: f64::from(cap.min(1000)) / 1000.0,
            speed_mm_s: f64::from(self.signed(addr::GOAL_SPEED).unsigned_abs()) / cps,
            // STS/HLS acceleration unit: 100 counts/s^2.
            accel_mm_s2: f64::from(self.regs[addr::ACCELERATION as usize]) * 100.0 / cps,
        }
    }

    fn step(&mut self, dt: f64, world: &[Barrier], load: Load) {
        let cmd = self.command();
        let was_tripped = self.joint.state.tripped;
        if world.is_empty() {
            self.joint.step(dt, &cmd, &self.objects, load);
        } else {
            let mut all = self.objects.clone();
            all.extend_from_slice(world);
            self.joint.step(dt, &cmd, &all, load);
        }
        if self.joint.state.tripped && !was_tripped {
            // The overload cut-out clears torque enable; it stays off until torque is toggled.
            self.regs[addr::TORQUE_ENABLE as usize] = 0;
        }
        let frac = self.joint.state.motor_force_n.abs() / self.joint.model.stall_force_n;
        let target = 28.0 + 40.0 * frac * frac;
        self.temperature_c += (target - self.temperature_c) * dt / 120.0;
    }

    /// Writes the present-value registers from the physics state.
    fn refresh(&mut self) {
        let s = self.joint.state;
        let cps = self.counts_per_mm;
        let dir = f64::from(self.direction);
        let pos = self.mm_to_raw(s.x_mm) + self.sensor_jitter();
        let speed = (dir * s.v_mm_s * cps).round() as i32;
        // Present_Load is not a force signal on these servos: ~0 at rest, ~1000 in free motion.
        let load_mag = (s.v_mm_s.abs() / (0.6 * self.joint.model.no_load_speed_mm_s) * 1000.0)
            .round()
            .min(1023.0) as i32;
        let load = if s.v_mm_s < 0.0 { -load_mag } else { load_mag };
        let frac = s.motor_force_n.abs() / self.joint.model.stall_force_n;
        put16(
            &mut self.regs,
            addr::PRESENT_POSITION,
            encode_sign_magnitude(pos, 15),
        );
        put16(
            &mut self.regs,
            addr::PRESENT_SPEED,
            encode_sign_magnitude(speed, 15),
        );
        put16(
            &mut self.regs,
            addr::PRESENT_LOAD,
            encode_sign_magnitude(load, 10),
        );
        self.regs[addr::TEMPERATURE as usize] = self.temperature_c.round() as u8;
        self.regs[addr::STATUS as usize] = self.faults().bits();
        self.regs[addr::MOVING as usize] = u8::from(s.v_mm_s.abs() > 0.05);
        // Present current in 6.5 mA units: ~0.13 A idle to ~2.7 A at stall.
        put16(
            &mut self.regs,
            addr::PRESENT_CURRENT,
            (20.0 + 400.0 * frac).round() as u16,
        );
    }

    /// This read's sensor error in counts (0 without noise).
    fn sensor_jitter(&mut self) -> i32 {
        let n = i32::from(self.sensor_noise_counts);
        if n == 0 {
            return 0;
        }
        let r = splitmix64(&mut self.sensor_state);
        (r % (2 * n as u64 + 1)) as i32 - n
    }

    /// Heats the motor to `c` degrees (fault injection: overheat).
    pub fn heat_to(&mut self, c: f64) {
        self.temperature_c = c;
    }

    /// Trips the overload cut-out now (fault injection), as the physics does under stall.
    pub fn trip_overload(&mut self) {
        self.joint.state.tripped = true;
        self.regs[addr::TORQUE_ENABLE as usize] = 0;
    }

    pub fn faults(&self) -> Faults {
        let mut bits = self.injected;
        if self.joint.state.tripped {
            bits |= Faults::OVERLOAD;
        }
        if self.temperature_c > f64::from(self.regs[addr::MAX_TEMPERATURE as usize]) {
            bits |= Faults::OVERHEAT;
        }
        Faults::from_bits(bits)
    }

    fn write(&mut self, a: u8, data: &[u8]) {
        let goal = addr::GOAL_POSITION as usize;
        if (a as usize) <= goal + 1 && a as usize + data.len() > goal {
            self.goal_writes += 1;
        }
        for (i, &b) in data.iter().enumerate() {
            let at = a as usize + i;
            // IDs 254 (broadcast) and 255 (a header byte) cannot be a servo's: a real servo
            // keeps its ID (found by the fuzzer: a servo at 255 made its replies undecodable).
            if at == addr::ID as usize && b > 253 {
                continue;
            }
            if at < addr::TABLE_SIZE && writable(at) {
                self.regs[at] = b;
                if at == addr::TORQUE_ENABLE as usize {
                    // Toggling torque clears a latched overload trip.
                    self.joint.reset_trip();
                }
            }
        }
    }

    fn read(&mut self, a: u8, len: u8) -> Vec<u8> {
        self.refresh();
        (0..len as usize)
            .map(|i| self.regs.get(a as usize + i).copied().unwrap_or(0))
            .collect()
    }

    fn status(&self, params: Vec<u8>) -> Frame {
        Frame::new(self.id(), self.faults().bits(), params)
    }

    /// A status packet and this servo's return delay register (for the wire timing).
    fn reply(&self, params: Vec<u8>) -> (Frame, u8) {
        (self.status(params), self.regs[addr::RETURN_DELAY as usize])
    }
}

/// One servo's status packet as it goes on the wire (garbage the line noise put before it
/// included), and the servo's return delay register (2 µs units).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reply {
    pub bytes: Vec<u8>,
    pub return_delay: u8,
}

/// Line noise the bank adds to its replies, to exercise the driver's recovery.
#[derive(Debug, Clone, Copy, Default)]
pub struct Noise {
    /// Every Nth status packet gets a wrong checksum (0: never).
    pub corrupt_every: u32,
    /// Every Nth reply burst is preceded by garbage bytes (0: never).
    pub garbage_every: u32,
    /// Bit-error rate on the line, both ways: each bit of every byte received and sent flips
    /// with this probability (seeded, reproducible).
    pub ber: f64,
    /// Seed of the bit errors.
    pub seed: u64,
}

/// The next number of a splitmix64 stream.
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Flips each bit of `bytes` with probability `ber` (splitmix64 stream in `state`).
fn flip_bits(bytes: &mut [u8], ber: f64, state: &mut u64) -> u64 {
    let mut flipped = 0;
    for b in bytes.iter_mut() {
        for bit in 0..8 {
            let z = splitmix64(state);
            if ((z >> 11) as f64 / (1u64 << 53) as f64) < ber {
                *b ^= 1 << bit;
                flipped += 1;
            }
        }
    }
    flipped
}

/// Several simulated servos on one bus.
#[derive(Debug, Default)]
pub struct ServoBank {
    pub servos: Vec<SimServo>,
    pub noise: Noise,
    decoder: FrameDecoder,
    t_s: f64,
    replies: u64,
    bursts: u64,
    /// Objects held by hands on this bus: (first servo ID of the hand, the object's world).
    pub worlds: Vec<(u8, ObjectWorld)>,
    /// Instructions acted on, and frames dropped as malformed.
    pub handled: u64,
    pub malformed: u64,
    /// Bits the line noise flipped.
    pub bits_flipped: u64,
    noise_state: u64,
    /// The next this many instructions are lost on the line (a USB adapter's hiccup, a
    /// brown-out of the bus): no servo acts on them or answers.
    pub blackout: u32,
    /// Scratch for each physics step: which servos a world stepped (kept to not allocate).
    in_world: Vec<bool>,
}

impl ServoBank {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a hand's seven servos, IDs first_id..first_id+6.
    pub fn add_hand(&mut self, p: &SimHandParams) {
        for j in 0..JOINT_COUNT {
            self.servos.push(SimServo::new(p.first_id + j as u8, p, j));
        }
    }

    pub fn time_s(&self) -> f64 {
        self.t_s
    }

    /// Gives every servo's position sensor a seeded jitter of up to `counts` either way.
    pub fn set_sensor_noise(&mut self, counts: u8, seed: u64) {
        for s in &mut self.servos {
            s.sensor_noise_counts = counts;
            s.sensor_state = seed ^ (u64::from(s.id()) << 56) ^ 0x5E45_0A15;
        }
    }

    pub fn servo(&self, id: u8) -> Option<&SimServo> {
        self.servos.iter().find(|s| s.id() == id)
    }

    pub fn servo_mut(&mut self, id: u8) -> Option<&mut SimServo> {
        self.servos.iter_mut().find(|s| s.id() == id)
    }

    /// Places an object of `width_mm` between the jaws driven by servo `id`: the jaw (half the
    /// opening) is blocked at width/2.
    pub fn place_between_jaws(&mut self, id: u8, width_mm: f64, stiffness_n_per_mm: f64) {
        if let Some(s) = self.servo_mut(id) {
            s.objects = vec![Barrier {
                at_mm: width_mm / 2.0,
                blocks_below: true,
                stiffness_n_per_mm,
                kind: BarrierKind::Fixture,
            }];
        }
    }

    /// Steps the physics up to `t_s` seconds (never backwards).
    pub fn advance_to(&mut self, t_s: f64) {
        while self.t_s + STEP_S <= t_s + 1e-12 {
            if self.worlds.is_empty() {
                for s in &mut self.servos {
                    s.step(STEP_S, &[], Load::default());
                }
            } else {
                self.step_with_worlds();
            }
            self.t_s += STEP_S;
        }
    }

    /// The world of the hand whose first servo ID is `first_id`, to change it.
    pub fn world_mut(&mut self, first_id: u8) -> Option<&mut ObjectWorld> {
        self.worlds
            .iter_mut()
            .find(|(id, _)| *id == first_id)
            .map(|(_, w)| w)
    }

    /// Places an object's world in the hand whose first servo ID is `first_id`.
    pub fn place_object(&mut self, first_id: u8, world: ObjectWorld) {
        self.worlds.retain(|(id, _)| *id != first_id);
        self.worlds.push((first_id, world));
    }

    pub fn world(&self, first_id: u8) -> Option<&ObjectWorld> {
        self.worlds
            .iter()
            .find(|(id, _)| *id == first_id)
            .map(|(_, w)| w)
    }

    fn step_with_worlds(&mut self) {
        let mut in_world = std::mem::take(&mut self.in_world);
        in_world.clear();
        in_world.resize(self.servos.len(), false);
        for (first, world) in &mut self.worlds {
            let mut idx = [0usize; JOINT_COUNT];
            let mut found = 0;
            for (j, slot) in idx.iter_mut().enumerate() {
                let id = first.wrapping_add(j as u8);
                if let Some(i) = self.servos.iter().position(|s| s.id() == id) {
                    *slot = i;
                    found += 1;
                }
            }
            if found != JOINT_COUNT {
                continue;
            }
            let q: [f64; JOINT_COUNT] =
                std::array::from_fn(|j| self.servos[idx[j]].joint.state.x_mm);
            let v: [f64; JOINT_COUNT] =
                std::array::from_fn(|j| self.servos[idx[j]].joint.state.v_mm_s);
            let loads = world.loads(&q, &v);
            for (j, &i) in idx.iter().enumerate() {
                self.servos[i].step(STEP_S, &loads[j].0, loads[j].1);
                in_world[i] = true;
            }
            let q1: [f64; JOINT_COUNT] =
                std::array::from_fn(|j| self.servos[idx[j]].joint.state.x_mm);
            world.advance(&q, &q1, STEP_S);
            let obs: [JointObs; JOINT_COUNT] = std::array::from_fn(|j| {
                let s = &self.servos[idx[j]];
                let cmd = s.command();
                JointObs {
                    x_mm: s.joint.state.x_mm,
                    v_mm_s: s.joint.state.v_mm_s,
                    goal_mm: cmd.goal_mm,
                    effort: if cmd.torque_enabled && !s.joint.state.tripped {
                        cmd.effort_fraction
                    } else {
                        0.0
                    },
                    held: s.joint.state.held,
                }
            });
            world.observe(&obs, STEP_S);
        }
        for (i, s) in self.servos.iter_mut().enumerate() {
            if !in_world[i] {
                s.step(STEP_S, &[], Load::default());
            }
        }
        self.in_world = in_world;
    }

    /// Takes received bytes; returns the reply bytes, if any.
    pub fn handle_bytes(&mut self, bytes: &[u8]) -> Vec<u8> {
        self.handle_bytes_timed(bytes)
            .into_iter()
            .flat_map(|r| r.bytes)
            .collect()
    }

    /// Takes received bytes; returns each servo's reply in the order they go on the wire, with
    /// what the wire timing needs (the emulator's `--pace wire`).
    pub fn handle_bytes_timed(&mut self, bytes: &[u8]) -> Vec<Reply> {
        if self.noise.ber > 0.0 {
            if self.noise_state == 0 {
                self.noise_state = self.noise.seed ^ 0x5EED;
            }
            let mut noisy = bytes.to_vec();
            self.bits_flipped += flip_bits(&mut noisy, self.noise.ber, &mut self.noise_state);
            let mut out = self.serve(&noisy);
            for r in &mut out {
                self.bits_flipped += flip_bits(&mut r.bytes, self.noise.ber, &mut self.noise_state);
            }
            return out;
        }
        self.serve(bytes)
    }

    /// The line's baud: what the first servo's BAUD register selects (1 Mbaud if none does).
    pub fn line_baud(&self) -> u32 {
        self.servos
            .first()
            .and_then(|s| super::wire::baud_of_index(s.regs[addr::BAUD as usize]))
            .unwrap_or(1_000_000)
    }

    fn serve(&mut self, bytes: &[u8]) -> Vec<Reply> {
        self.decoder.push(bytes);
        let mut out: Vec<Reply> = Vec::new();
        while let Some(frame) = self.decoder.next_frame() {
            match Instruction::from_frame(&frame) {
                Ok(_) if self.blackout > 0 => self.blackout -= 1,
                Ok(ins) => {
                    self.handled += 1;
                    let replies = self.handle(&ins);
                    let mut garbage = false;
                    if !replies.is_empty() {
                        self.bursts += 1;
                        let n = self.noise.garbage_every;
                        garbage = n > 0 && self.bursts.is_multiple_of(u64::from(n));
                    }
                    for (r, return_delay) in replies {
                        self.replies += 1;
                        let mut bytes = Vec::with_capacity(r.params.len() + 12);
                        if std::mem::take(&mut garbage) {
                            bytes.extend_from_slice(&[0x00, 0xFF, 0x42, 0xFF, 0xFF, 0xFF]);
                        }
                        r.encode_into(&mut bytes);
                        let n = self.noise.corrupt_every;
                        if n > 0 && self.replies.is_multiple_of(u64::from(n)) {
                            if let Some(last) = bytes.last_mut() {
                                *last ^= 0x5A;
                            }
                        }
                        out.push(Reply {
                            bytes,
                            return_delay,
                        });
                    }
                }
                Err(_) => self.malformed += 1,
            }
        }
        out
    }

    fn handle(&mut self, ins: &Instruction) -> Vec<(Frame, u8)> {
        let answer = |s: &SimServo, id: u8| !s.silent && id != BROADCAST;
        match ins {
            Instruction::Ping { id } => self
                .servos
                .iter()
                .filter(|s| s.id() == *id && !s.silent)
                .map(|s| s.reply(vec![]))
                .collect(),
            // A read whose reply cannot fit one status packet is not answered (as a real servo
            // that cannot serve it stays silent); the bus survives it.
            Instruction::Read { len, .. } | Instruction::SyncRead { len, .. }
                if usize::from(*len) > Frame::MAX_PARAMS =>
            {
                self.malformed += 1;
                vec![]
            }
            Instruction::Read { id, addr, len } => self
                .servos
                .iter_mut()
                .filter(|s| s.id() == *id && !s.silent)
                .map(|s| {
                    let data = s.read(*addr, *len);
                    s.reply(data)
                })
                .collect(),
            Instruction::Write { id, addr, data } => {
                let mut out = vec![];
                for s in self.servos.iter_mut() {
                    if s.id() == *id || *id == BROADCAST {
                        s.write(*addr, data);
                        if answer(s, *id) {
                            out.push(s.reply(vec![]));
                        }
                    }
                }
                out
            }
            Instruction::SyncRead { addr, len, ids } => {
                let mut out = vec![];
                for id in ids {
                    if let Some(s) = self.servos.iter_mut().find(|s| s.id() == *id) {
                        if !s.silent {
                            let data = s.read(*addr, *len);
                            out.push(s.reply(data));
                        }
                    }
                }
                out
            }
            Instruction::SyncWrite { addr, items, .. } => {
                for (id, data) in items {
                    if let Some(s) = self.servos.iter_mut().find(|s| s.id() == *id) {
                        s.write(*addr, data);
                    }
                }
                vec![]
            }
            // REG_WRITE/RESET/RECOVERY are acknowledged (unicast) but not emulated; ACTION is
            // broadcast (no reply); an instruction code the servo does not know gets silence.
            Instruction::Other { id, code, .. } => {
                let known = matches!(*code, inst::REG_WRITE | inst::RECOVERY | inst::RESET);
                if !known {
                    self.malformed += 1;
                }
                self.servos
                    .iter()
                    .filter(|s| known && s.id() == *id && answer(s, *id))
                    .map(|s| s.reply(vec![]))
                    .collect()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use feetech::table::{position_write, Feedback};

    fn bank() -> ServoBank {
        let spec = tasks::HandConfig::load(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/hands/left.toml"
        ))
        .unwrap()
        .spec;
        let mut b = ServoBank::new();
        b.add_hand(&SimHandParams::from_spec(&spec, [2048; 7]));
        b
    }

    fn frames(bytes: &[u8]) -> Vec<Frame> {
        let mut d = FrameDecoder::new();
        d.push(bytes);
        std::iter::from_fn(|| d.next_frame()).collect()
    }

    /// Inputs the fuzzer found (kept in `tests/fuzz-regressions/`): every reply decodes.
    #[test]
    fn fuzz_regressions_give_replies_that_decode() {
        let c = tasks::HandConfig::load(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/hands/left.toml"
        ))
        .unwrap();
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fuzz-regressions");
        for e in std::fs::read_dir(dir).unwrap() {
            let data = std::fs::read(e.unwrap().path()).unwrap();
            let mut b = crate::backend::sim_bank(&c, None);
            let out = b.handle_bytes(&data);
            let mut d = FrameDecoder::new();
            d.push(&out);
            while d.next_frame().is_some() {}
            assert_eq!(d.stats.bad_checksums, 0);
        }
    }

    #[test]
    fn a_read_too_long_for_one_packet_gets_silence_and_the_bank_serves_on() {
        let c = tasks::HandConfig::load(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/hands/left.toml"
        ))
        .unwrap();
        let mut b = crate::backend::sim_bank(&c, None);
        // FF FF 00 04 02 00 FE chk: servo 0, 254 bytes from address 0.
        let read = Instruction::Read {
            id: 0,
            addr: 0,
            len: 254,
        }
        .encode();
        assert!(b.handle_bytes(&read).is_empty());
        let ping = Instruction::Ping { id: 0 }.encode();
        assert!(!b.handle_bytes(&ping).is_empty(), "still answers a ping");
    }

    #[test]
    fn answers_ping_read_and_sync_read_in_id_order() {
        let mut b = bank();
        let r = frames(&b.handle_bytes(&Instruction::Ping { id: 3 }.encode()));
        assert_eq!(r, vec![Frame::new(3, 0, vec![])]);
        assert!(b
            .handle_bytes(&Instruction::Ping { id: 9 }.encode())
            .is_empty());
        let r = frames(
            &b.handle_bytes(
                &Instruction::Read {
                    id: 0,
                    addr: addr::MODEL,
                    len: 2,
                }
                .encode(),
            ),
        );
        assert_eq!(u16_le(&r[0].params), HL3915.number);
        let ids = vec![4, 0, 6];
        let r = frames(
            &b.handle_bytes(
                &Instruction::SyncRead {
                    addr: 56,
                    len: 6,
                    ids: ids.clone(),
                }
                .encode(),
            ),
        );
        assert_eq!(r.iter().map(|f| f.id).collect::<Vec<_>>(), ids);
        // q0 starts at 30 mm, direction +1, zero 2048
        let fb = Feedback::parse(&r[1].params).unwrap();
        assert_eq!(fb.position, 2048 + (30.0f64 * 81.487).round() as i32);
    }

    #[test]
    fn bad_checksum_instruction_is_never_acted_on() {
        let mut b = bank();
        let mut w = Instruction::Write {
            id: 0,
            addr: addr::TORQUE_ENABLE,
            data: vec![1],
        }
        .encode();
        *w.last_mut().unwrap() ^= 1;
        assert!(b.handle_bytes(&w).is_empty());
        assert_eq!(b.servo(0).unwrap().regs[addr::TORQUE_ENABLE as usize], 0);
        assert_eq!(b.handled, 0);
    }

    #[test]
    fn enabling_torque_without_writing_the_goal_snaps_to_the_stale_goal() {
        let mut b = bank();
        let x0 = b.servo(0).unwrap().joint.state.x_mm;
        b.handle_bytes(
            &Instruction::Write {
                id: 0,
                addr: addr::GOAL_TORQUE,
                data: vec![0xF4, 0x01],
            }
            .encode(),
        );
        b.handle_bytes(
            &Instruction::Write {
                id: 0,
                addr: addr::TORQUE_ENABLE,
                data: vec![1],
            }
            .encode(),
        );
        b.advance_to(1.0);
        let x1 = b.servo(0).unwrap().joint.state.x_mm;
        assert!(
            (x1 - 26.0).abs() < 1.0 && (x0 - x1).abs() > 3.0,
            "{x0} -> {x1}"
        );
    }

    #[test]
    fn sync_write_moves_the_joint_and_current_follows_force() {
        let mut b = bank();
        b.place_between_jaws(0, 20.0, 150.0);
        b.handle_bytes(
            &Instruction::Write {
                id: 0,
                addr: addr::TORQUE_ENABLE,
                data: vec![1],
            }
            .encode(),
        );
        let goal = 2048; // q0 = 0 mm: closes onto the object
        let w = Instruction::SyncWrite {
            addr: 41,
            len: 7,
            items: vec![(0, position_write(0, goal, 400, 1600).to_vec())],
        };
        b.handle_bytes(&w.encode());
        b.advance_to(2.0);
        let s = b.servo(0).unwrap();
        assert!(
            (s.joint.state.x_mm - 10.0).abs() < 0.5,
            "{}",
            s.joint.state.x_mm
        );
        let cur = |b: &mut ServoBank| {
            let f = frames(
                &b.handle_bytes(
                    &Instruction::Read {
                        id: 0,
                        addr: addr::PRESENT_CURRENT,
                        len: 2,
                    }
                    .encode(),
                ),
            );
            u16_le(&f[0].params)
        };
        let squeezing = cur(&mut b);
        b.handle_bytes(
            &Instruction::SyncWrite {
                addr: 41,
                len: 7,
                items: vec![(0, position_write(0, 2048 + 2400, 400, 1600).to_vec())],
            }
            .encode(),
        );
        b.advance_to(4.0);
        let free = cur(&mut b);
        assert!(
            squeezing > 2 * free,
            "current {squeezing} squeezing vs {free} at rest"
        );
    }
}
