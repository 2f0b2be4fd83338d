//! The three processes of a live run — plant, reference, controller — as
//! loops around the libraries, talking over iceoryx2 (`sprout_common::link`).
//!
//! Two clocks:
//! - **lockstep**: the plant publishes state k, waits for the input that
//!   answers it, then advances exactly one period `Ts`. The reference answers
//!   each state with the window at the state's time, the controller waits for
//!   both. Deterministic: the same computation as `sprout sim`, over IPC.
//! - **realtime**: wall clock from a shared `CLOCK_MONOTONIC` epoch. The plant
//!   integrates at its own rate with the latest input held (watchdog → safe
//!   input), the controller samples the newest state every `Ts`, the
//!   reference publishes windows at its own rate and the controller
//!   interpolates them at its sample times.
//!
//! Every wait is bounded by `--peer-timeout`.

use std::thread;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, ValueEnum};
use nalgebra::Vector3;
use sprout_common::link::{Link, LinkError, Publisher, Subscriber};
use sprout_common::msg::{
    self, ControlInput, Instance, PlantState, ReferenceWindow, now_ns, plant_flags,
};
use sprout_common::scenario::{MAX_HORIZON, ReferenceSpec, SolveMode};
use sprout_common::{ReferencePoint, Scenario, kinematics};
use sprout_plant::{Plant, PlantConfig, PlantFlags, Robot, SimulatedPlant, Watchdog};
use sprout_reference::Reference;

/// How the processes keep time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Default)]
pub enum Clock {
    /// Plant advances one period per answered state: deterministic, fast.
    #[default]
    Lockstep,
    /// Wall clock, as on hardware.
    Realtime,
}

impl Clock {
    pub fn as_str(self) -> &'static str {
        match self {
            Clock::Lockstep => "lockstep",
            Clock::Realtime => "realtime",
        }
    }
}

/// Flags every live process takes.
#[derive(Debug, Clone, Args)]
pub struct ProcessArgs {
    /// Instance name: every service lives under `sprout/<instance>/…`, so
    /// several systems can run side by side.
    #[arg(long, default_value = "default")]
    pub instance: String,
    /// Built-in scenario name or path to a scenario .toml file.
    #[arg(long)]
    pub scenario: String,
    /// lockstep (deterministic, as fast as possible) or realtime (wall clock).
    #[arg(long, value_enum, default_value_t = Clock::Lockstep)]
    pub clock: Clock,
    /// Realtime: CLOCK_MONOTONIC (ns) of simulated time 0, shared by the
    /// three processes (the launcher passes it; default: now).
    #[arg(long)]
    pub epoch_ns: Option<u64>,
    /// Give up when a peer has been silent this long (s).
    #[arg(long, default_value_t = 10.0)]
    pub peer_timeout: f64,
    /// Override the controller horizon N (all processes must agree).
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Override the NMPC solve mode (sqp | rti).
    #[arg(long)]
    pub mode: Option<String>,
    /// Pin this process to one CPU (0-based). Plant and controller on CPUs
    /// of their own keep their busy-polls from ever sharing a core; see
    /// `sprout run --pin`.
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,
    /// Lower this process's priority (nice value, 0–19): for the processes
    /// around the loop that should never preempt it (`sprout run --pin`
    /// runs the reference at 10).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(i32).range(0..=19))]
    pub nice: Option<i32>,
    /// Run at real-time priority SCHED_FIFO N (1–99; needs root or
    /// CAP_SYS_NICE): no ordinary task, kernel threads included, can then
    /// preempt this process (`sprout run --rt` runs the controller at 50).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(i32).range(1..=99))]
    pub fifo: Option<i32>,
}

impl ProcessArgs {
    /// The scenario with overrides applied and validated.
    pub fn load_scenario(&self) -> Result<Scenario> {
        let mut s = Scenario::load(&self.scenario)?;
        if let Some(n) = self.horizon {
            s.controller.horizon = n;
        }
        if let Some(m) = &self.mode {
            s.controller.mode = parse_mode(m)?;
        }
        s.validate(&self.scenario)?;
        Ok(s)
    }

    pub fn instance(&self) -> Result<Instance> {
        Ok(Instance::new(&self.instance)?)
    }

    pub fn timeout(&self) -> Duration {
        Duration::from_secs_f64(self.peer_timeout.max(0.001))
    }

    fn epoch(&self) -> u64 {
        self.epoch_ns.unwrap_or_else(now_ns)
    }
}

pub fn parse_mode(m: &str) -> Result<SolveMode> {
    match m {
        "sqp" => Ok(SolveMode::Sqp),
        "rti" => Ok(SolveMode::Rti),
        other => bail!("unknown mode `{other}` (sqp | rti)"),
    }
}

/// Simulated time since `epoch_ns` (s).
fn sim_now(epoch_ns: u64) -> f64 {
    sim_time_at(now_ns(), epoch_ns)
}

/// CLOCK_MONOTONIC (ns) of simulated time `t` (s, clamped to ≥ 0).
fn stamp_at(epoch_ns: u64, t: f64) -> u64 {
    epoch_ns + (t.max(0.0) * 1e9) as u64
}

/// Simulated time (s) at CLOCK_MONOTONIC `stamp_ns`.
fn sim_time_at(stamp_ns: u64, epoch_ns: u64) -> f64 {
    stamp_ns.saturating_sub(epoch_ns) as f64 * 1e-9
}

/// Sleep until simulated time `t` (s) since `epoch_ns`.
fn sleep_until(epoch_ns: u64, t: f64) {
    let target = stamp_at(epoch_ns, t);
    let now = now_ns();
    if target > now {
        thread::sleep(Duration::from_nanos(target - now));
    }
}

/// Let timed sleeps of this thread overrun by at most 1 µs instead of the
/// default 50 µs (no privilege needed); SCHED_FIFO threads have none anyway.
pub fn tight_timer_slack() {
    // SAFETY: prctl(PR_SET_TIMERSLACK) only changes this thread's timer slack.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1000 as libc::c_ulong, 0, 0, 0);
    }
}

/// Set once this process is pinned to a CPU of its own (`--cpu`).
static PINNED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Run this process on `cpu` only (sched_setaffinity); busy-polls then
/// stop yielding.
pub fn pin_to_cpu(cpu: usize) -> Result<()> {
    run_on_cpus(&[cpu])?;
    PINNED.store(true, std::sync::atomic::Ordering::Relaxed);
    Ok(())
}

/// Restrict the calling thread (and the threads and processes it starts
/// later) to `cpus`.
pub fn run_on_cpus(cpus: &[usize]) -> Result<()> {
    let online = thread::available_parallelism().map_or(1, |n| n.get());
    if cpus.is_empty() {
        bail!("no CPU given");
    }
    // SAFETY: a zeroed cpu_set_t is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &cpu in cpus {
        if cpu >= online || cpu >= libc::CPU_SETSIZE as usize {
            bail!("no CPU {cpu} (this machine has {online})");
        }
        // SAFETY: cpu is within the set's bounds (checked above).
        unsafe { libc::CPU_SET(cpu, &mut set) };
    }
    // SAFETY: a valid set of the size passed; pid 0 = the calling thread.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc != 0 {
        bail!("sched_setaffinity: {}", std::io::Error::last_os_error());
    }
    Ok(())
}

/// Set once this process runs at SCHED_FIFO (`--fifo`).
static FIFO: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Switch the calling thread to SCHED_FIFO `prio`.
pub fn run_fifo(prio: i32) -> Result<()> {
    let param = libc::sched_param {
        sched_priority: prio,
    };
    // SAFETY: a valid sched_param; pid 0 = the calling thread.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
        bail!(
            "SCHED_FIFO refused ({}): needs root, CAP_SYS_NICE or an rtprio limit (ulimit -r)",
            std::io::Error::last_os_error()
        );
    }
    FIFO.store(true, std::sync::atomic::Ordering::Relaxed);
    Ok(())
}

/// Whether this process may use SCHED_FIFO (tried on a throwaway thread).
pub fn fifo_permitted() -> bool {
    thread::spawn(|| run_fifo(1).is_ok())
        .join()
        .unwrap_or(false)
}

/// Raise the calling thread's nice value to `nice` (never needs a
/// privilege; Linux applies it to this thread only).
pub fn lower_priority(nice: i32) {
    // SAFETY: setpriority only changes this thread's nice value.
    unsafe {
        libc::setpriority(libc::PRIO_PROCESS, 0, nice);
    }
}

/// One round of the controller's busy-poll for the plant's state. Unpinned,
/// it gives the core away whenever anything else is ready to run there: on
/// two cores the plant and the controller can land on the same one, and a
/// plain spin then holds it for a whole scheduler slice (1.5–3 ms measured)
/// while the plant it waits for cannot run (`sched_yield` costs ≈ 0.3 µs
/// when nothing else is runnable). Pinned to a core of its own, it spins.
fn spin_round_for_peer() {
    if PINNED.load(std::sync::atomic::Ordering::Relaxed) {
        std::hint::spin_loop();
    } else {
        // SAFETY: sched_yield has no arguments and no memory effects.
        unsafe {
            libc::sched_yield();
        }
    }
}

/// How the realtime plant waits between ticks and for inputs.
///
/// Sleeping costs no CPU, but a virtual CPU woken by a timer or an event runs
/// 5–80 µs late, now and then over 100 µs (more when the core is busy), and
/// that lateness is plant tick jitter and input latency. So by default the
/// plant sleeps most of a tick and busy-polls only the last `tick_spin_us`
/// before it (≈ 10 % of a core at 1 kHz). Pinned to a core of its own
/// (`--cpu`, `sprout run --pin`) it busy-polls all the time: the core is its
/// own, and nothing else then stands between it and a tick or an input.
#[derive(Debug, Clone, Copy, Args)]
pub struct PlantWait {
    /// Busy-poll all the time (the default when pinned with --cpu): lowest
    /// latency and jitter, one core busy.
    #[arg(long)]
    pub spin: bool,
    /// Unpinned: busy-poll this long before each tick instead of sleeping to
    /// it (µs; 0 sleeps to the deadline).
    #[arg(long, default_value_t = PlantWait::DEFAULT.tick_spin_us)]
    pub tick_spin_us: u64,
}

impl PlantWait {
    pub const DEFAULT: PlantWait = PlantWait {
        spin: false,
        tick_spin_us: 100,
    };

    fn spins_always(&self) -> bool {
        self.spin || PINNED.load(std::sync::atomic::Ordering::Relaxed)
    }
}

impl Default for PlantWait {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// A plant busy-polling at SCHED_FIFO sleeps this long after each tick
/// (still woken at once by an input): the kernel stops a real-time task
/// that runs more than 950 ms in a second for the rest of it (RT bandwidth
/// limit), and 10 % asleep keeps it well clear of that.
const FIFO_REST_NS: u64 = 100_000;

/// The wire flags of a plant tick.
pub fn wire_flags(f: PlantFlags) -> u32 {
    let mut w = 0;
    if f.contains(PlantFlags::SAFE_INPUT) || f.contains(PlantFlags::INVALID_INPUT) {
        w |= plant_flags::SAFE_INPUT;
    }
    if f.contains(PlantFlags::STALE_INPUT) {
        w |= plant_flags::STALE_INPUT;
    }
    if f.contains(PlantFlags::NO_INPUT) {
        w |= plant_flags::NO_INPUT_YET;
    }
    if f.contains(PlantFlags::INPUT_LIMITED) {
        w |= plant_flags::INPUT_SATURATED;
    }
    w
}

/// The goal of a goal-reaching scenario (SPEC §5 stop rule), if any.
fn stop_goal(s: &Scenario) -> Option<Vector3<f64>> {
    match (&s.reference, s.stop_at_goal) {
        (ReferenceSpec::Goal { position }, true) => Some(Vector3::from(*position)),
        _ => None,
    }
}

/// Wait for a message matching `accept`, up to `timeout`.
///
/// Every few milliseconds `publishers` get `update_connections()`: iceoryx2
/// hands a late subscriber the history sample only when the publisher looks
/// at its connections, and a process blocked here publishes nothing else.
fn wait_matching<M: msg::Message>(
    sub: &Subscriber<M>,
    timeout: Duration,
    publishers: &dyn Fn() -> Result<()>,
    mut accept: impl FnMut(&M) -> bool,
) -> Result<Option<M>> {
    const POLL: Duration = Duration::from_millis(10);
    let deadline = Instant::now() + timeout;
    loop {
        while let Some(m) = sub.next()? {
            if accept(&m) {
                return Ok(Some(m));
            }
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(None);
        }
        if let Some(m) = sub.wait_next(left.min(POLL))?
            && accept(&m)
        {
            return Ok(Some(m));
        }
        publishers()?;
    }
}

/// How long the realtime controller busy-polls for the first state after
/// its sampling instant (a bit more than one 1 kHz plant tick).
const FRESH_SPIN: Duration = Duration::from_micros(1500);

/// How early the realtime controller wakes before its sampling instant: a
/// timer wake-up of an idle virtual CPU is now and then several hundred µs
/// late (≈ 1 % of a core at 10 Hz).
const PRE_WAKE: Duration = Duration::from_micros(1000);

/// Busy-poll `sub` for a message matching `accept`, up to `limit`.
fn spin_for<M: msg::Message>(
    sub: &Subscriber<M>,
    limit: Duration,
    mut accept: impl FnMut(&M) -> bool,
) -> Result<Option<M>> {
    let deadline = Instant::now() + limit;
    loop {
        while let Some(m) = sub.next()? {
            if accept(&m) {
                return Ok(Some(m));
            }
        }
        if Instant::now() >= deadline {
            return Ok(None);
        }
        spin_round_for_peer();
    }
}

// ---------------------------------------------------------------- plant --

/// The plant process: simulates the robot and publishes its state.
pub fn run_plant(args: &ProcessArgs, rate_hz: Option<f64>, wait: PlantWait) -> Result<()> {
    let scenario = args.load_scenario()?;
    let instance = args.instance()?;
    let link = open_role("plant", &instance)?;
    let states = link.publisher::<PlantState>()?;
    let inputs = link.subscriber::<ControlInput>()?;
    let config = PlantConfig::from_scenario(&scenario);
    let mut plant = SimulatedPlant::new(&config, scenario.initial.to_vector());
    let disturbed = if scenario.plant.disturbance.is_some() {
        plant_flags::DISTURBED
    } else {
        0
    };
    match args.clock {
        Clock::Lockstep => plant_lockstep(
            args, &scenario, &link, &states, &inputs, &mut plant, disturbed,
        ),
        Clock::Realtime => {
            let rate = rate_hz.unwrap_or(scenario.plant.rate_hz);
            plant_realtime(
                args, &scenario, &link, &states, &inputs, &mut plant, disturbed, rate, wait,
            )
        }
    }
}

fn plant_lockstep(
    args: &ProcessArgs,
    scenario: &Scenario,
    link: &Link,
    states: &Publisher<PlantState>,
    inputs: &Subscriber<ControlInput>,
    plant: &mut SimulatedPlant,
    disturbed: u32,
) -> Result<()> {
    let ts = scenario.ts;
    let steps = scenario.steps();
    let goal = stop_goal(scenario);
    let mut u_applied = Vector3::zeros();
    let mut flags = 0;
    let mut held = (0u64, 0u64);
    for k in 0..=steps {
        if link.termination_requested() {
            bail!("plant: terminated");
        }
        let t = k as f64 * ts;
        let q = plant.configuration();
        let p = kinematics::forward(&q);
        let at_goal = goal.is_some_and(|g| (p - g).norm() < scenario.goal_tolerance);
        let last = at_goal || k == steps;
        let mut state = PlantState::new(k as u64 + 1, t, &q, &p, &u_applied, flags | disturbed);
        (state.input_seq, state.input_received_ns) = held;
        if last {
            state.flags |= plant_flags::FINAL;
        }
        states.publish(&state)?;
        if last {
            return Ok(());
        }
        let refresh = || Ok(states.update_connections()?);
        let input = wait_matching(inputs, args.timeout(), &refresh, |i| {
            i.state_seq == state.seq
        })?
        .ok_or_else(|| {
            anyhow!(
                "plant: no input answering state {} within {:?}",
                state.seq,
                args.timeout()
            )
        })?;
        held = (input.seq, now_ns());
        plant.set_input(&input.u_vector(), t);
        let tick = plant.advance(ts, t);
        u_applied = tick.u_applied;
        flags = wire_flags(tick.flags);
    }
    Ok(())
}

/// Serve a robot in the plant role in realtime: the timing, the watchdog
/// (safe input u = 0 after `plant.watchdog_periods · Ts` without a fresh
/// input), publishing and shutdown of `sprout-plant`, around any [`Robot`]
/// — the simulator, or a hardware bridge.
pub fn serve_robot<R: Robot>(
    args: &ProcessArgs,
    role: &str,
    robot: R,
    rate_hz: f64,
    wait: PlantWait,
) -> Result<()> {
    let scenario = args.load_scenario()?;
    let instance = args.instance()?;
    let link = open_role(role, &instance)?;
    let states = link.publisher::<PlantState>()?;
    let inputs = link.subscriber::<ControlInput>()?;
    let watchdog = Watchdog::new(scenario.plant.watchdog_periods * scenario.ts);
    let mut plant = Plant::with_robot(robot, watchdog, None);
    plant_realtime(
        args, &scenario, &link, &states, &inputs, &mut plant, 0, rate_hz, wait,
    )
}

#[allow(clippy::too_many_arguments)]
fn plant_realtime<R: Robot>(
    args: &ProcessArgs,
    scenario: &Scenario,
    link: &Link,
    states: &Publisher<PlantState>,
    inputs: &Subscriber<ControlInput>,
    plant: &mut Plant<R>,
    disturbed: u32,
    rate_hz: f64,
    wait: PlantWait,
) -> Result<()> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        bail!("plant: rate must be > 0 Hz, got {rate_hz}");
    }
    let epoch = args.epoch();
    let dt = 1.0 / rate_hz;
    let duration = scenario.duration;
    let goal = stop_goal(scenario);
    let mut held = (0u64, 0u64);
    let mut tick_no: u64 = 0;
    let mut u_applied = Vector3::zeros();
    let mut flags = plant_flags::NO_INPUT_YET;
    let tick_spin_ns = wait.tick_spin_us.saturating_mul(1000);
    let spin_always = wait.spins_always();
    let fifo = FIFO.load(std::sync::atomic::Ordering::Relaxed);
    let mut next_slot: Option<sprout_common::link::Loan<'_, PlantState>> = None;
    tight_timer_slack();
    sleep_until(epoch, 0.0);
    loop {
        if link.termination_requested() {
            bail!("plant: terminated");
        }
        let t = tick_no as f64 * dt;
        let q = plant.configuration();
        let p = plant.tip_position();
        let stale = plant.robot().measurement_stale();
        let at_goal = !stale && goal.is_some_and(|g| (p - g).norm() < scenario.goal_tolerance);
        let last = at_goal || t >= duration - 0.5 * dt;
        let mut state = PlantState::new(tick_no + 1, t, &q, &p, &u_applied, flags | disturbed);
        (state.input_seq, state.input_received_ns) = held;
        if stale {
            // A bridge without a current measurement: the device is stopped
            // (or unreachable); say so rather than pass old q off as new.
            state.flags |= plant_flags::DEVICE_STALE | plant_flags::SAFE_INPUT;
            state.u_applied = [0.0; 3];
        }
        if last {
            state.flags |= plant_flags::FINAL;
        }
        match next_slot.take() {
            Some(slot) => slot.publish(&state)?,
            None => states.publish(&state)?,
        };
        if last {
            return Ok(());
        }
        // The next state's slot, loaned now rather than at the tick.
        next_slot = Some(states.loan()?);
        // Integrate [t, t + dt). Sleep on the input event rather than the
        // clock, so a new input is taken the moment it arrives: the part of
        // the tick before it runs on the old input (exact ZOH either way).
        let end = t + dt;
        let mut now_t = t;
        let mut moved = Vector3::zeros();
        let mut tick_flags = PlantFlags::NONE;
        let end_ns = stamp_at(epoch, end);
        let tick_start_ns = stamp_at(epoch, t);
        loop {
            let now = now_ns();
            if now >= end_ns {
                break;
            }
            // Pinned or --spin: busy-poll throughout (at SCHED_FIFO after a
            // short rest, see FIFO_REST); else sleep to just before the tick.
            let spin_from = if !spin_always {
                end_ns.saturating_sub(tick_spin_ns)
            } else if fifo {
                tick_start_ns + FIFO_REST_NS
            } else {
                0
            };
            let input = match inputs.latest_until(end_ns, spin_from) {
                Err(LinkError::Interrupted { .. }) => bail!("plant: terminated"),
                other => other?,
            };
            if let Some(input) = input {
                // Received = applied: the simulated robot takes the input at
                // this instant (t_in), the integration below only catches up
                // with the old one.
                let received = now_ns();
                let t_in = sim_time_at(received, epoch).clamp(now_t, end);
                let part = plant.advance(t_in - now_t, now_t);
                moved += part.u_applied * (t_in - now_t);
                tick_flags |= part.flags;
                now_t = t_in;
                held = (input.seq, received);
                plant.set_input(&input.u_vector(), t_in);
            }
        }
        let part = plant.advance(end - now_t, now_t);
        moved += part.u_applied * (end - now_t);
        tick_flags |= part.flags;
        u_applied = moved / dt;
        flags = wire_flags(tick_flags);
        tick_no += 1;
    }
}

// ------------------------------------------------------------ reference --

/// The reference process: publishes reference windows.
pub fn run_reference(args: &ProcessArgs, rate_hz: f64) -> Result<()> {
    let scenario = args.load_scenario()?;
    let instance = args.instance()?;
    let link = open_role("reference", &instance)?;
    let windows = link.publisher::<ReferenceWindow>()?;
    let mut states = link.subscriber::<PlantState>()?;
    let mut resubscribed = Instant::now();
    let reference = Reference::from_spec(&scenario.reference);
    let ts = scenario.ts;
    let mut points = [ReferencePoint::default(); MAX_HORIZON];
    let mut window = ReferenceWindow::EMPTY;
    let mut seq = 0u64;
    let mut publish = |t0: f64, window: &mut ReferenceWindow| -> Result<()> {
        seq += 1;
        reference.window_into(t0, ts, &mut points);
        window.seq = seq;
        window.t0 = t0;
        window.dt = ts;
        window.set_points(&points)?;
        windows.publish(window)?;
        Ok(())
    };
    match args.clock {
        Clock::Lockstep => loop {
            if link.termination_requested() {
                bail!("reference: terminated");
            }
            let refresh = || Ok(windows.update_connections()?);
            let Some(state) = wait_matching(&states, args.timeout(), &refresh, |_| true)? else {
                bail!("reference: no plant state within {:?}", args.timeout());
            };
            if state.has(plant_flags::FINAL) {
                return Ok(());
            }
            publish(state.sim_time, &mut window)?;
        },
        Clock::Realtime => {
            if !(rate_hz.is_finite() && rate_hz > 0.0) {
                bail!("reference: rate must be > 0 Hz, got {rate_hz}");
            }
            // Time comes from the plant (the master clock): the newest
            // state's sim time plus its age, so the windows line up with the
            // plant's time however the processes were started.
            let period = Duration::from_secs_f64(1.0 / rate_hz);
            let refresh = || Ok(windows.update_connections()?);
            let mut newest = wait_matching(&states, args.timeout(), &refresh, |_| true)?
                .ok_or_else(|| anyhow!("reference: no plant state within {:?}", args.timeout()))?;
            let mut next = Instant::now();
            loop {
                if link.termination_requested() {
                    bail!("reference: terminated");
                }
                if let Some(state) = states.latest()? {
                    newest = state;
                }
                if newest.has(plant_flags::FINAL) {
                    return Ok(());
                }
                let age = now_ns().saturating_sub(newest.stamp_ns) as f64 * 1e-9;
                if age > args.peer_timeout {
                    bail!("reference: no plant state for {age:.1} s");
                }
                // See the controller: a restarted plant may need a fresh
                // subscription to be seen.
                if age > 1.0 && resubscribed.elapsed() > Duration::from_secs(1) {
                    states = link.subscriber::<PlantState>()?;
                    resubscribed = Instant::now();
                }
                publish(newest.sim_time + age, &mut window)?;
                next += period;
                std::thread::sleep(next.saturating_duration_since(Instant::now()));
            }
        }
    }
}

/// The reference at `t + k·Ts`, k = 1..=out.len(), from a window taken at
/// `w.t0` with spacing `w.dt`: linear interpolation between its samples,
/// the last one held. Exact (no interpolation) when `t = t0` and `Ts = dt`.
pub fn window_at(w: &ReferenceWindow, t: f64, ts: f64, out: &mut [ReferencePoint]) -> Result<()> {
    let len = w.len();
    if len == 0 || w.dt.is_nan() || w.dt <= 0.0 {
        bail!("reference window {} is empty or has dt = {}", w.seq, w.dt);
    }
    let offset = (t - w.t0) / w.dt;
    let ratio = ts / w.dt;
    for (k, slot) in out.iter_mut().enumerate() {
        // Sample i (0-based) is at t0 + (i+1)·dt.
        let pos = offset + (k as f64 + 1.0) * ratio - 1.0;
        let pos = pos.clamp(0.0, (len - 1) as f64);
        let i = pos.floor() as usize;
        let frac = pos - i as f64;
        let a = w.point(i).expect("index < len");
        *slot = if frac == 0.0 || i + 1 >= len {
            a
        } else {
            let b = w.point(i + 1).expect("index < len");
            ReferencePoint {
                p: a.p + frac * (b.p - a.p),
                q: a.q + frac * (b.q - a.q),
            }
        };
    }
    Ok(())
}

// ----------------------------------------------------------- controller --

/// Why a state or window is not fit for the solver (`None`: fine).
///
/// Non-finite numbers are always rejected; with constraints on, so is an
/// arc length outside its range (beyond a small tolerance) — a sensor or
/// bridge fault, not a state to plan from. Angles are not range-checked:
/// the disturbance can push them slightly past their bounds and the OCP
/// recovers from that.
pub fn state_problem(state: &PlantState, scenario: &Scenario) -> Option<String> {
    let vals = state
        .q
        .iter()
        .chain(&state.p)
        .chain(std::iter::once(&state.sim_time));
    if vals.clone().any(|v| !v.is_finite()) {
        return Some(format!(
            "non-finite value in state {}: q {:?} p {:?}",
            state.seq, state.q, state.p
        ));
    }
    if scenario.controller.constraints {
        let (lo, hi) = (scenario.bounds.q_min[0], scenario.bounds.q_max[0]);
        let tol = 1e-6 * (1.0 + hi.abs());
        if state.q[0] < lo - tol || state.q[0] > hi + tol {
            return Some(format!(
                "arc length {} m of state {} outside [{lo}, {hi}]",
                state.q[0], state.seq
            ));
        }
    }
    if state.q[1].abs() > 1e3 || state.q[2].abs() > 1e3 {
        return Some(format!(
            "implausible angles in state {}: {:?}",
            state.seq, state.q
        ));
    }
    None
}

/// Why a reference window is not fit for the solver (`None`: fine).
pub fn window_problem(w: &ReferenceWindow) -> Option<String> {
    if w.is_empty() || !(w.dt.is_finite() && w.dt > 0.0) || !w.t0.is_finite() {
        return Some(format!(
            "reference window {} is empty or has bad timing (t0 {}, dt {})",
            w.seq, w.t0, w.dt
        ));
    }
    for (i, r) in w.points().enumerate() {
        if r.p
            .iter()
            .chain(r.q.iter())
            .any(|v| !v.is_finite() || v.abs() > 1e6)
        {
            return Some(format!(
                "reference window {} sample {i} is not finite or out of range",
                w.seq
            ));
        }
    }
    None
}

/// Logs a condition once when it starts and once when it clears.
struct Condition {
    name: &'static str,
    active: bool,
}

impl Condition {
    fn new(name: &'static str) -> Self {
        Self {
            name,
            active: false,
        }
    }
    /// Returns true when the condition has just cleared.
    fn set(&mut self, active: bool, t: f64, detail: impl FnOnce() -> String) -> bool {
        let cleared = self.active && !active;
        if active && !self.active {
            eprintln!(
                "sprout-controller: t = {t:.3} s: {}: {}",
                self.name,
                detail()
            );
        } else if cleared {
            eprintln!("sprout-controller: t = {t:.3} s: {} cleared", self.name);
        }
        self.active = active;
        cleared
    }
}

/// The controller process: answers plant states with growth inputs.
///
/// Fault behaviour (realtime): no fresh plant state → publish nothing
/// (nothing it cannot stand behind) and resume, from a cold start, when
/// states return; a reference that stopped → follow the last window to its
/// end, then hold u = 0; a bad state or window → u = 0 with status
/// `rejected_input`, never the solver. Each is logged when it starts and
/// when it clears. In lockstep a silent peer ends the process (exit 1).
pub fn run_controller(args: &ProcessArgs) -> Result<()> {
    let scenario = args.load_scenario()?;
    let instance = args.instance()?;
    let link = open_role("controller", &instance)?;
    let mut states = link.subscriber::<PlantState>()?;
    let mut resubscribed = Instant::now();
    let windows = link.subscriber::<ReferenceWindow>()?;
    let inputs = link.publisher::<ControlInput>()?;
    let mut controller = crate::build_controller(&scenario)?;
    let ts = scenario.ts;
    let n = scenario.controller.horizon;
    let mut points = vec![ReferencePoint::default(); n];
    let mut window = ReferenceWindow::EMPTY;
    let mut have_window = false;
    let mut u_prev = Vector3::zeros();
    let mut seq = 0u64;
    let mut last_state_seq = 0u64;
    let epoch = args.epoch();
    let mut k: u64 = 0;
    let refresh = || Ok(inputs.update_connections()?);
    // A state older than this is stale (the plant publishes every tick).
    let stale_after_ns = (0.5 * ts * 1e9) as u64;
    let mut plant_silent = Condition::new("no fresh plant state, not commanding");
    let mut bad_state = Condition::new("rejected plant state, safe input");
    let mut bad_window = Condition::new("rejected reference window, safe input");
    let mut reference_ended = Condition::new("reference window exhausted, holding u = 0");
    // The input slot loaned in the realtime preparation phase.
    let mut loan = None;
    if args.clock == Clock::Realtime {
        tight_timer_slack();
    }
    loop {
        if link.termination_requested() {
            bail!("controller: terminated");
        }
        let state = match args.clock {
            Clock::Lockstep => wait_matching(&states, args.timeout(), &refresh, |s| {
                s.seq > last_state_seq
            })?
            .ok_or_else(|| anyhow!("controller: no new plant state within {:?}", args.timeout()))?,
            Clock::Realtime => {
                // Wake a little before the sampling instant and busy-poll
                // across it: a timer wake-up of a virtual CPU is 5–80 µs
                // late, sometimes far more, which would otherwise delay
                // taking the instant's state (or miss it and take the next
                // tick's).
                let t_k = k as f64 * ts;
                let instant_ns = stamp_at(epoch, t_k);
                sleep_until(epoch, t_k - PRE_WAKE.as_secs_f64());
                k += 1;
                // Preparation phase: everything that does not need the
                // state — the input's shared-memory slot and the newest
                // reference window — before the instant, off the
                // state → input path.
                loan = Some(inputs.loan()?);
                if let Some(w) = windows.latest()? {
                    window = w;
                    have_window = true;
                }
                // The plant publishes every tick: take the first state
                // published at or after the sampling instant (already here
                // if this process woke late), or the newest if none comes.
                let newest = states.latest()?;
                if newest.is_some_and(|s| s.has(plant_flags::FINAL)) {
                    return Ok(());
                }
                let at_instant =
                    |s: &PlantState| s.stamp_ns >= instant_ns || s.has(plant_flags::FINAL);
                let newest_seq = newest.map_or(last_state_seq, |s| s.seq);
                let fresh = match newest.filter(at_instant) {
                    Some(s) => Some(s),
                    // Due within one plant tick: busy-poll for it (≤ PRE_WAKE
                    // + FRESH_SPIN per Ts, 1–2.5 % of a core at 10 Hz) instead
                    // of an event wake-up on the state → controller path,
                    // then fall back to sleeping on the event.
                    None => match spin_for(&states, PRE_WAKE + FRESH_SPIN, at_instant)? {
                        Some(s) => Some(s),
                        None => wait_matching(&states, Duration::from_millis(20), &refresh, |s| {
                            s.seq > newest_seq || s.has(plant_flags::FINAL)
                        })?,
                    },
                };
                let candidate = fresh.or(newest).filter(|s| {
                    s.seq != last_state_seq && now_ns().saturating_sub(s.stamp_ns) <= stale_after_ns
                });
                let t_now = sim_now(epoch);
                match candidate {
                    Some(s) => {
                        if plant_silent.set(false, t_now, String::new) {
                            // The plant came back (maybe a new one): plan afresh.
                            controller.reset();
                        }
                        s
                    }
                    None => {
                        plant_silent.set(true, t_now, || "no plant state newer than 0.5·Ts".into());
                        // A plant restarted after a crash is not always seen
                        // by subscribers that knew the dead one: subscribe
                        // afresh once a second while it is silent.
                        if resubscribed.elapsed() > Duration::from_secs(1) {
                            states = link.subscriber::<PlantState>()?;
                            resubscribed = Instant::now();
                        }
                        continue;
                    }
                }
            }
        };
        let received = now_ns();
        if state.has(plant_flags::FINAL) {
            return Ok(());
        }
        if state.seq <= last_state_seq && args.clock == Clock::Lockstep {
            continue;
        }
        last_state_seq = state.seq;
        let t = state.sim_time;
        // Reference: lockstep waits for the window of this state; realtime
        // takes the newest.
        match args.clock {
            Clock::Lockstep => {
                if !(have_window && window.t0 == t) {
                    window = wait_matching(&windows, args.timeout(), &refresh, |w| w.t0 == t)?
                        .ok_or_else(|| {
                            anyhow!(
                                "controller: no reference window for t = {t} within {:?}",
                                args.timeout()
                            )
                        })?;
                    have_window = true;
                }
            }
            Clock::Realtime => {} // taken in the preparation phase
        }
        seq += 1;
        let mut input = ControlInput::answering(seq, &state, received, &Vector3::zeros());
        let state_fault = state_problem(&state, &scenario);
        let window_fault = if have_window {
            window_problem(&window)
        } else {
            None
        };
        let exhausted = !have_window || window.time_of(window.len().saturating_sub(1)) < t;
        bad_state.set(state_fault.is_some(), t, || {
            state_fault.clone().unwrap_or_default()
        });
        bad_window.set(window_fault.is_some(), t, || {
            window_fault.clone().unwrap_or_default()
        });
        if state_fault.is_some() || window_fault.is_some() {
            input.status = sprout_controller::StepStatus::RejectedInput.code();
        } else if exhausted {
            reference_ended.set(true, t, || {
                if have_window {
                    format!(
                        "last window ends at t = {:.3} s",
                        window.time_of(window.len() - 1)
                    )
                } else {
                    "no window yet".into()
                }
            });
            input.status = sprout_controller::StepStatus::FallbackZero.code();
        } else {
            if reference_ended.set(false, t, String::new) {
                controller.reset();
            }
            window_at(&window, t, ts, &mut points)?;
            let report = controller.step(&sprout_controller::StepInput {
                t,
                q: state.q_vector(),
                u_prev,
                window: &points,
            });
            input.u = [report.u[0], report.u[1], report.u[2]];
            input.solve_time_us = report.solve_time * 1e6;
            input.kkt_residual = report.kkt_residual;
            input.status = report.status.code();
            input.sqp_iterations = report.sqp_iterations;
            input.qp_iterations = report.qp_iterations;
        }
        match loan.take() {
            Some(slot) => slot.publish(&input)?,
            None => inputs.publish(&input)?,
        };
        u_prev = input.u_vector();
    }
}

/// Refused: another live process holds this role on the instance.
#[derive(Debug, thiserror::Error)]
#[error("instance `{instance}` already has a running {role} ({node}); use another --instance")]
pub struct RoleInUse {
    pub instance: String,
    pub role: String,
    pub node: String,
}

/// Open this process's node after removing what dead processes of the
/// instance left behind (shared memory under /dev/shm, files under
/// /tmp/iceoryx2, via iceoryx2's dead-node API), and refuse to start when a
/// live process already plays the role.
pub fn open_role(role: &str, instance: &Instance) -> Result<Link> {
    use sprout_common::link::{Liveness, NodeFilter, cleanup_dead_nodes, list_nodes};
    let report = cleanup_dead_nodes(NodeFilter::Instance(instance), Duration::from_secs(2))?;
    let _ = report;
    let wanted = msg::node_name(role, instance)?;
    for node in list_nodes(NodeFilter::Instance(instance))? {
        if node.liveness == Liveness::Alive && node.name.as_deref() == Some(wanted.as_str()) {
            return Err(RoleInUse {
                instance: instance.as_str().to_string(),
                role: role.to_string(),
                node: format!(
                    "{wanted}, pid {}",
                    node.pid.map_or("?".into(), |p| p.to_string())
                ),
            }
            .into());
        }
    }
    Ok(Link::open(role, instance)?)
}

/// The `--mode` override check used by binaries before anything starts.
pub fn check(args: &ProcessArgs) -> Result<Scenario> {
    args.load_scenario().context("invalid configuration")
}

/// Run a process body: configuration errors exit 2 before anything starts,
/// runtime errors exit 1, both with a message naming the process.
pub fn exit_code(
    name: &str,
    args: &ProcessArgs,
    body: impl FnOnce() -> Result<()>,
) -> std::process::ExitCode {
    if let Err(e) = check(args) {
        eprintln!("{name}: {e:#}");
        return std::process::ExitCode::from(2);
    }
    if let Some(cpu) = args.cpu
        && let Err(e) = pin_to_cpu(cpu)
    {
        eprintln!("{name}: --cpu {cpu}: {e:#}");
        return std::process::ExitCode::from(2);
    }
    if let Some(nice) = args.nice {
        lower_priority(nice);
    }
    if let Some(prio) = args.fifo
        && let Err(e) = run_fifo(prio)
    {
        eprintln!("{name}: --fifo {prio}: {e:#}");
        return std::process::ExitCode::from(2);
    }
    match body() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) if e.downcast_ref::<RoleInUse>().is_some() => {
            eprintln!("{name}: {e:#}");
            std::process::ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("{name}: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn allowed_cpus() -> Vec<usize> {
        // SAFETY: a zeroed set, filled by sched_getaffinity for this thread.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            assert_eq!(
                libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set),
                0
            );
            (0..libc::CPU_SETSIZE as usize)
                .filter(|&c| libc::CPU_ISSET(c, &set))
                .collect()
        }
    }

    #[test]
    fn run_on_cpus_restricts_the_calling_thread_only() {
        let before = allowed_cpus();
        let inside = thread::spawn(|| {
            run_on_cpus(&[0]).unwrap();
            allowed_cpus()
        })
        .join()
        .unwrap();
        assert_eq!(inside, vec![0]);
        assert_eq!(allowed_cpus(), before, "the test thread was not touched");
        let err = run_on_cpus(&[usize::MAX]).unwrap_err().to_string();
        assert!(err.contains("no CPU"), "{err}");
        assert!(run_on_cpus(&[]).is_err());
    }
}
