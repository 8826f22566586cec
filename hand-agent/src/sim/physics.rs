//! Physics of one rack-and-pinion joint driven by a position-controlled HLS servo.
//!
//! The model is overdamped (a geared servo on a dovetail rail). The servo's position loop asks
//! for a force that follows the position error (`kp`), capped by the effort registers, with two
//! features of Feetech's firmware: outside its dead zone (control-table registers 26/27, CW/CCW
//! dead zone, in counts) the loop puts out at least its *minimum startup force* (register 24),
//! ramped in over a couple of counts, so a free joint creeps the last fraction of a millimetre
//! onto its goal instead of stopping where friction balances `kp`; and with an acceleration set
//! (register 41) it runs a trapezoidal profile, braking at that acceleration so it arrives on the
//! goal instead of overshooting it. Coulomb friction holds the joint still until the net force
//! exceeds it (so efforts below the floor do not move it); contact with the hard stops and with
//! objects is a stiff spring; velocity is net force over damping, capped by the goal speed and
//! the no-load speed. The step is semi-implicit in the spring terms, so stiff contacts are stable
//! at a 1 ms step. Sustained high force at a stall trips the overload cut-out, which latches until
//! torque is toggled. Time is whatever the caller passes in: this module has no clock.
//!
//! Each step also reports what held the joint ([`Held`]): the barrier pushing back hardest
//! against the motor, whether the motor was at its effort cap, and the friction and loads it
//! worked against, so the world can say why a joint stopped short of its goal.

/// Parameters of the simulated servo and transmission (the world's truth, not the driver's).
#[derive(Debug, Clone, PartialEq)]
pub struct ServoModel {
    /// Rack force at full effort (stall torque / pinion radius).
    pub stall_force_n: f64,
    /// Force per mm of position error inside the servo's position loop.
    pub kp_n_per_mm: f64,
    /// Viscous damping of the geared drive.
    pub damping_n_s_per_mm: f64,
    pub no_load_speed_mm_s: f64,
    pub stop_stiffness_n_per_mm: f64,
    /// Overload trips when |force| stays above this fraction of stall at a stall ...
    pub overload_fraction: f64,
    /// ... for this long (facts file: cap 550/1000 at a deep goal trips in about 3 s).
    pub overload_trip_s: f64,
    /// The least force the position loop puts out outside its dead zone (Feetech's "minimum
    /// startup force", register 24), as a fraction of stall. It is below the overload fraction,
    /// so a bounded bite of a few counts never trips the servo.
    pub min_force_fraction: f64,
    /// The span (mm) over which that least force ramps in past the dead zone.
    pub min_force_ramp_mm: f64,
    /// The dead zone (mm) inside which the loop puts out nothing beyond `kp` (registers 26/27:
    /// one count either side by default).
    pub dead_zone_mm: f64,
}

impl ServoModel {
    /// An HL-3915 on the hand's 16 mm pinion.
    pub fn hl3915(stall_force_n: f64, no_load_speed_mm_s: f64) -> Self {
        ServoModel {
            stall_force_n,
            kp_n_per_mm: 40.0,
            damping_n_s_per_mm: 0.5,
            no_load_speed_mm_s,
            stop_stiffness_n_per_mm: 2000.0,
            overload_fraction: 0.5,
            overload_trip_s: 3.0,
            // Above the horizontal joints' rail friction (0.12 of stall), so a free jaw or
            // fingertip reaches its goal; well below the overload fraction (0.5), and reached by
            // `kp` at 0.7 mm, so bites and contacts deeper than that push as before. The z joint
            // also lifts the aux gripper (0.38): that load still leaves it short by
            // friction / kp, as the facts file's loaded fingers are.
            min_force_fraction: 0.16,
            min_force_ramp_mm: 2.0 / COUNTS_PER_MM,
            dead_zone_mm: 1.0 / COUNTS_PER_MM,
        }
    }

    /// The force (N, signed like `error_mm`) the position loop asks for at a position error,
    /// before the effort cap, and its slope (N/mm) there.
    pub fn loop_force(&self, error_mm: f64) -> (f64, f64) {
        let e = error_mm.abs();
        let linear = self.kp_n_per_mm * e;
        let min_force = self.min_force_fraction * self.stall_force_n;
        let past = e - self.dead_zone_mm;
        let floor = if past <= 0.0 {
            0.0
        } else {
            min_force * (past / self.min_force_ramp_mm).min(1.0)
        };
        if linear >= floor {
            (linear.copysign(error_mm), self.kp_n_per_mm)
        } else if past < self.min_force_ramp_mm {
            (floor.copysign(error_mm), min_force / self.min_force_ramp_mm)
        } else {
            (floor.copysign(error_mm), 0.0)
        }
    }

    /// How far from its goal a free joint settles against `resist_n` of friction and drag under
    /// an effort cap of `cap_n`: where the loop's force first exceeds the resistance.
    pub fn settle_error_mm(&self, resist_n: f64, cap_n: f64) -> f64 {
        if resist_n >= cap_n {
            return f64::INFINITY;
        }
        let min_force = self.min_force_fraction * self.stall_force_n;
        let by_floor = if resist_n < min_force {
            self.dead_zone_mm + self.min_force_ramp_mm * resist_n / min_force
        } else {
            f64::INFINITY
        };
        by_floor.min(resist_n / self.kp_n_per_mm)
    }
}

/// The hand's transmission: 4096 counts per turn of a 16 mm pitch-diameter pinion (facts file).
const COUNTS_PER_MM: f64 = 4096.0 / (16.0 * std::f64::consts::PI);

/// What a barrier is, for saying what stopped a joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BarrierKind {
    /// The joint's own end of travel (its rack's hard stop).
    #[default]
    Travel,
    /// A part of the object, met by the pads (index into the object's parts).
    Part(usize),
    /// A mechanism's end stop, felt through the part that is held (index into the parts).
    EndStop(usize),
    /// Something placed between the jaws by a test rig, not an object's part.
    Fixture,
}

/// Something that blocks a joint: a hard stop or an object between the jaws.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Barrier {
    /// Joint position (mm) where contact begins.
    pub at_mm: f64,
    /// True if it blocks motion toward smaller positions (an object between closing jaws).
    pub blocks_below: bool,
    pub stiffness_n_per_mm: f64,
    pub kind: BarrierKind,
}

impl Barrier {
    /// Contact force on the joint (positive pushes toward larger positions) and its stiffness.
    fn force(&self, x: f64) -> (f64, f64) {
        let pen = if self.blocks_below {
            self.at_mm - x
        } else {
            x - self.at_mm
        };
        if pen <= 0.0 {
            return (0.0, 0.0);
        }
        let f = self.stiffness_n_per_mm * pen;
        (
            if self.blocks_below { f } else { -f },
            self.stiffness_n_per_mm,
        )
    }
}

/// Forces the world's mechanisms put on a joint this step, besides barriers.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Load {
    /// Extra Coulomb resistance (N): a thread's torque felt at a fingertip, a plunger's friction.
    pub drag_n: f64,
    /// A steady force (N, positive toward larger positions): a spring's return, a preload.
    pub bias_n: f64,
    /// The part whose mechanism puts this load on the joint, if any.
    pub part: Option<usize>,
}

/// What held the joint during its last step: how hard the motor pushed, whether that was its
/// cap, and what pushed back.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Held {
    /// Motor force (N, signed like positions).
    pub motor_n: f64,
    /// The motor was at its effort cap (the position loop asked for more).
    pub capped: bool,
    /// The barrier in contact pushing hardest against the motor, and its force (N).
    pub barrier: Option<(BarrierKind, f64)>,
    /// The joint's own Coulomb friction (N).
    pub friction_n: f64,
    /// How far from its goal the position loop settles against this step's friction and drag
    /// (mm; infinite if they exceed the effort cap).
    pub settle_mm: f64,
    /// The world's load on the joint this step.
    pub load: Load,
}

/// What the servo's registers ask of the joint this step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    pub torque_enabled: bool,
    pub goal_mm: f64,
    /// Effort cap as a fraction of stall (min of goal torque, torque limit, max torque).
    pub effort_fraction: f64,
    /// Speed cap in mm/s (0: the no-load speed).
    pub speed_mm_s: f64,
    /// Acceleration limit in mm/s^2 (0: none).
    pub accel_mm_s2: f64,
}

/// The joint's physical state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointState {
    pub x_mm: f64,
    pub v_mm_s: f64,
    /// Motor force last step.
    pub motor_force_n: f64,
    pub overload_s: f64,
    pub tripped: bool,
    /// What held the joint during the last step.
    pub held: Held,
}

/// One joint: its travel, friction and state.
#[derive(Debug, Clone, PartialEq)]
pub struct JointPhysics {
    pub model: ServoModel,
    pub travel_mm: f64,
    pub friction_n: f64,
    pub state: JointState,
}

impl JointPhysics {
    pub fn new(model: ServoModel, travel_mm: f64, friction_n: f64, x_mm: f64) -> Self {
        JointPhysics {
            model,
            travel_mm,
            friction_n,
            state: JointState {
                x_mm,
                ..JointState::default()
            },
        }
    }

    /// Clears the overload latch (the servo saw torque enable written).
    pub fn reset_trip(&mut self) {
        self.state.tripped = false;
        self.state.overload_s = 0.0;
    }

    /// Advances by `dt` seconds under `cmd`, with `objects` blocking the joint as well as its
    /// stops, and the world's `load` on it.
    pub fn step(&mut self, dt: f64, cmd: &Command, objects: &[Barrier], load: Load) {
        let m = &self.model;
        let s = &mut self.state;
        let enabled = cmd.torque_enabled && !s.tripped;
        let cap = if enabled {
            cmd.effort_fraction.clamp(0.0, 1.0) * m.stall_force_n
        } else {
            0.0
        };
        let (raw, slope) = m.loop_force(cmd.goal_mm - s.x_mm);
        let (motor, k_motor) = if raw.abs() < cap {
            (raw, slope)
        } else {
            (cap.copysign(raw), 0.0)
        };
        let stops = [
            Barrier {
                at_mm: 0.0,
                blocks_below: true,
                stiffness_n_per_mm: m.stop_stiffness_n_per_mm,
                kind: BarrierKind::Travel,
            },
            Barrier {
                at_mm: self.travel_mm,
                blocks_below: false,
                stiffness_n_per_mm: m.stop_stiffness_n_per_mm,
                kind: BarrierKind::Travel,
            },
        ];
        let (mut contact, mut k_contact) = (0.0, 0.0);
        let mut against: Option<(BarrierKind, f64)> = None;
        for b in stops.iter().chain(objects) {
            let (f, k) = b.force(s.x_mm);
            contact += f;
            k_contact += k;
            // A barrier pushing against the motor's push is what holds the joint back.
            if f != 0.0 && f.signum() != motor.signum() && against.is_none_or(|(_, a)| f.abs() > a)
            {
                against = Some((b.kind, f.abs()));
            }
        }
        let net = motor + contact + load.bias_n;
        let friction = self.friction_n + load.drag_n.max(0.0);
        let v = if net.abs() <= friction {
            0.0
        } else {
            let drive = net - friction.copysign(net);
            // Semi-implicit: the spring terms see the end-of-step position.
            let dx = dt * drive / (m.damping_n_s_per_mm + dt * (k_motor + k_contact));
            let v = dx / dt;
            let vmax = if enabled && cmd.speed_mm_s > 0.0 {
                cmd.speed_mm_s.min(m.no_load_speed_mm_s)
            } else {
                m.no_load_speed_mm_s
            };
            v.clamp(-vmax, vmax)
        };
        let v = if cmd.accel_mm_s2 > 0.0 && enabled {
            // A trapezoidal profile: speed up at most at the set acceleration, and never go
            // faster toward the goal than braking at it allows. Slowing down is not limited (a
            // contact stops the joint at once).
            let a = cmd.accel_mm_s2;
            let error = cmd.goal_mm - s.x_mm;
            let v = if v * error > 0.0 {
                v.clamp(
                    -(2.0 * a * error.abs()).sqrt(),
                    (2.0 * a * error.abs()).sqrt(),
                )
            } else {
                v
            };
            let dv = a * dt;
            if v.abs() > s.v_mm_s.abs() && v * s.v_mm_s >= 0.0 {
                v.clamp(s.v_mm_s - dv, s.v_mm_s + dv)
            } else if v * s.v_mm_s < 0.0 {
                // Reversing: through zero at the set acceleration.
                v.clamp(-dv, dv)
            } else {
                v
            }
        } else {
            v
        };
        s.x_mm += v * dt;
        s.v_mm_s = v;
        s.motor_force_n = motor;
        s.held = Held {
            motor_n: motor,
            capped: enabled && k_motor == 0.0 && cap > 0.0,
            barrier: against,
            friction_n: self.friction_n,
            settle_mm: m.settle_error_mm(friction, cap),
            load,
        };
        let straining = motor.abs() >= m.overload_fraction * m.stall_force_n && v.abs() < 1.0;
        s.overload_s = if straining {
            s.overload_s + dt
        } else {
            (s.overload_s - dt).max(0.0)
        };
        if s.overload_s >= m.overload_trip_s {
            s.tripped = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.001;

    fn joint(x: f64) -> JointPhysics {
        JointPhysics::new(ServoModel::hl3915(173.75, 83.78), 52.0, 0.12 * 173.75, x)
    }

    fn cmd(goal: f64, effort: f64, speed: f64) -> Command {
        Command {
            torque_enabled: true,
            goal_mm: goal,
            effort_fraction: effort,
            speed_mm_s: speed,
            accel_mm_s2: 0.0,
        }
    }

    fn run(j: &mut JointPhysics, c: &Command, objects: &[Barrier], secs: f64) {
        for _ in 0..(secs / DT).round() as usize {
            j.step(DT, c, objects, Load::default());
        }
    }

    #[test]
    fn free_move_is_speed_capped_and_settles_on_the_goal() {
        let mut j = joint(10.0);
        run(&mut j, &cmd(40.0, 0.3, 30.0), &[], 0.5);
        assert!(
            (j.state.x_mm - 25.0).abs() < 0.5,
            "moved at 30 mm/s: {}",
            j.state.x_mm
        );
        run(&mut j, &cmd(40.0, 0.3, 30.0), &[], 1.0);
        let short = (40.0 - j.state.x_mm) * COUNTS_PER_MM;
        assert!(
            short.abs() <= 5.0,
            "settles on the goal: {short} counts off"
        );
    }

    /// A 300-count step of a free joint: (peak overshoot, final error), both in counts.
    fn step_response(friction: f64, effort: f64, speed_mm_s: f64, accel_mm_s2: f64) -> (f64, f64) {
        let from = 20.0;
        let step = 300.0 / COUNTS_PER_MM;
        let mut j = JointPhysics::new(
            ServoModel::hl3915(173.75, 83.78),
            52.0,
            friction * 173.75,
            from,
        );
        let c = Command {
            accel_mm_s2,
            ..cmd(from + step, effort, speed_mm_s)
        };
        let mut peak: f64 = 0.0;
        for _ in 0..2000 {
            j.step(DT, &c, &[], Load::default());
            peak = peak.max(j.state.x_mm - (from + step));
        }
        (
            peak * COUNTS_PER_MM,
            (j.state.x_mm - (from + step)) * COUNTS_PER_MM,
        )
    }

    #[test]
    fn an_unloaded_300_count_step_settles_within_5_counts_without_overshoot() {
        // A horizontal joint (rail friction 0.12 of stall); full and part effort; no speed cap
        // and 60 mm/s; no acceleration limit and the SDK's usual 50 and 254 (x 100 counts/s^2).
        for friction in [0.12] {
            for effort in [1.0, 0.8, 0.5] {
                for speed in [0.0, 60.0] {
                    for acc in [0.0, 50.0, 254.0] {
                        let a = acc * 100.0 / COUNTS_PER_MM;
                        let (over, err) = step_response(friction, effort, speed, a);
                        let at = format!(
                            "friction {friction}, effort {effort}, speed {speed}, acc {acc}"
                        );
                        assert!(over <= 30.0, "overshoot {over:.1} counts > 10 % ({at})");
                        assert!(
                            err.abs() <= 5.0,
                            "settled {err:.1} counts from the goal ({at})"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_goal_inside_the_dead_zone_does_not_move_the_joint_and_one_past_it_does() {
        let model = ServoModel::hl3915(173.75, 83.78);
        assert_eq!(
            model.loop_force(0.5 / COUNTS_PER_MM).0,
            0.5 / COUNTS_PER_MM * 40.0
        );
        let mut j = joint(20.0);
        run(&mut j, &cmd(20.0 + 1.0 / COUNTS_PER_MM, 1.0, 0.0), &[], 0.5);
        assert_eq!(j.state.x_mm, 20.0, "one count is inside the dead zone");
        run(&mut j, &cmd(20.0 + 4.0 / COUNTS_PER_MM, 1.0, 0.0), &[], 0.5);
        let err = (j.state.x_mm - 20.0) * COUNTS_PER_MM - 4.0;
        assert!(err.abs() <= 3.0, "a 4-count step ends {err:.2} counts off");
    }

    #[test]
    fn a_bounded_bite_pushes_with_kp_and_below_the_overload_force() {
        let model = ServoModel::hl3915(173.75, 83.78);
        let (f, _) = model.loop_force(-2.0);
        assert_eq!(f, -80.0, "2 mm of bite: kp x 2 mm");
        assert!(model.min_force_fraction < model.overload_fraction);
        // The least force never reaches the overload threshold, at any bite up to 2 mm.
        for counts in 2..163 {
            let (f, _) = model.loop_force(f64::from(counts) / COUNTS_PER_MM);
            assert!(
                f < model.overload_fraction * model.stall_force_n,
                "{counts}: {f}"
            );
        }
    }

    #[test]
    fn effort_below_friction_does_not_move() {
        let mut j = joint(10.0);
        run(&mut j, &cmd(40.0, 0.10, 30.0), &[], 1.0);
        assert_eq!(j.state.x_mm, 10.0);
    }

    #[test]
    fn hard_stops_and_objects_block() {
        let mut j = joint(10.0);
        run(&mut j, &cmd(-20.0, 0.3, 60.0), &[], 1.0);
        assert!(
            j.state.x_mm < 0.0 && j.state.x_mm > -0.02,
            "{}",
            j.state.x_mm
        );
        let obj = Barrier {
            at_mm: 15.0,
            blocks_below: true,
            stiffness_n_per_mm: 100.0,
            kind: BarrierKind::Fixture,
        };
        let mut j = joint(30.0);
        run(&mut j, &cmd(0.0, 0.3, 20.0), &[obj], 2.0);
        // penetration = (cap - friction) / k
        let expect = 15.0 - (0.3 - 0.12) * 173.75 / 100.0;
        assert!(
            (j.state.x_mm - expect).abs() < 0.01,
            "{} vs {expect}",
            j.state.x_mm
        );
        assert!(j.state.v_mm_s.abs() < 1e-3, "{}", j.state.v_mm_s);
    }

    #[test]
    fn each_step_says_what_held_the_joint() {
        // Against its own end of travel.
        let mut j = joint(10.0);
        run(&mut j, &cmd(-20.0, 0.3, 60.0), &[], 1.0);
        let h = j.state.held;
        assert!(h.capped, "{h:?}");
        assert_eq!(h.barrier.map(|b| b.0), Some(BarrierKind::Travel), "{h:?}");
        // Against a part between the jaws.
        let part = Barrier {
            at_mm: 15.0,
            blocks_below: true,
            stiffness_n_per_mm: 100.0,
            kind: BarrierKind::Part(2),
        };
        let mut j = joint(30.0);
        run(&mut j, &cmd(0.0, 0.3, 20.0), &[part], 2.0);
        assert_eq!(
            j.state.held.barrier.map(|b| b.0),
            Some(BarrierKind::Part(2))
        );
        // A barrier on the far side does not hold it back.
        let behind = Barrier {
            at_mm: 40.0,
            blocks_below: false,
            stiffness_n_per_mm: 100.0,
            kind: BarrierKind::EndStop(1),
        };
        let mut j = joint(30.0);
        run(&mut j, &cmd(20.0, 0.3, 20.0), &[behind], 2.0);
        assert_eq!(j.state.held.barrier, None);
        assert!(!j.state.held.capped, "reached its goal: {:?}", j.state.held);
        // A stall: a load stronger than the capped motor, no barrier.
        let mut j = joint(30.0);
        let spring = Load {
            drag_n: 0.0,
            bias_n: 60.0,
            part: Some(3),
        };
        for _ in 0..1000 {
            j.step(DT, &cmd(10.0, 0.3, 20.0), &[], spring);
        }
        let h = j.state.held;
        assert!(h.capped && h.barrier.is_none(), "{h:?}");
        assert_eq!(h.load.part, Some(3));
        assert!(j.state.v_mm_s.abs() < 1e-9 && (j.state.x_mm - 30.0).abs() < 1e-9);
    }

    #[test]
    fn deep_goal_trips_overload_in_about_three_seconds_and_latches() {
        let obj = Barrier {
            at_mm: 15.0,
            blocks_below: true,
            stiffness_n_per_mm: 100.0,
            kind: BarrierKind::Fixture,
        };
        let mut j = joint(15.0);
        let deep = cmd(0.0, 0.55, 20.0);
        let mut t = 0.0;
        while !j.state.tripped && t < 10.0 {
            j.step(DT, &deep, &[obj], Load::default());
            t += DT;
        }
        assert!((2.9..3.2).contains(&t), "tripped after {t} s");
        run(&mut j, &deep, &[obj], 1.0);
        assert_eq!(j.state.motor_force_n, 0.0, "torque stays off while latched");
        j.reset_trip();
        // a bounded bite (goal 2 mm past contact) holds without tripping
        let bite = cmd(j.state.x_mm - 2.0, 0.55, 20.0);
        run(&mut j, &bite, &[obj], 10.0);
        assert!(!j.state.tripped);
        assert!(
            j.state.motor_force_n.abs() > 40.0,
            "{}",
            j.state.motor_force_n
        );
    }
}
