//! How fast a sleeping process is woken by another
//! (`cargo bench -p sprout-ipc --bench event_wakeup`): a sender publishes
//! a stamped sample every millisecond and wakes the receiver, which sleeps
//! until woken and takes it; the figure is stamp → taken (CLOCK_MONOTONIC,
//! p50 / p90 / p99 / max in µs) for
//!
//! - iceoryx2's `ipc` service, its event (a Unix datagram socket) waited
//!   on in a WaitSet, as Sprout's processes wait;
//! - the same service, the event waited on by the listener itself;
//! - a service type of the same concepts but a POSIX semaphore in shared
//!   memory as its event (a futex on Linux; its listener has no file
//!   descriptor, so no WaitSet can wait on it);
//! - a Unix stream socket, the receiver in a blocking read.
//!
//! The receiver spawns the sender (this binary, `--peer KIND NAME`).

use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::*;
use sprout_ipc::msg::now_ns;

type Error = Box<dyn std::error::Error>;

/// iceoryx2's `ipc` service with a shared-memory semaphore as its event.
#[derive(Debug, Clone)]
struct SemaphoreService {}

impl iceoryx2::service::Service for SemaphoreService {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: std::fmt::Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: std::fmt::Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = event::SemaphoreShmCountingBitSet;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + std::fmt::Debug + Abandonable> =
        arc_sync_policy::single_threaded::SingleThreaded<T>;
    type BlackboardMgmt<KeyType: Send + Sync + std::fmt::Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<SemaphoreService> for SemaphoreService {}

const WARMUP: usize = 200;
const SAMPLES: usize = 5000;
const INTERVAL: Duration = Duration::from_millis(1);

/// A node and the two services of the topic `name`: its samples and its
/// wake-ups (as Sprout pairs them).
#[allow(clippy::type_complexity)] // the node and its two services
fn topic<S: iceoryx2::service::Service>(
    name: &str,
) -> Result<
    (
        iceoryx2::node::Node<S>,
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, u64, ()>,
        iceoryx2::service::port_factory::event::PortFactory<S>,
    ),
    Error,
> {
    let node = NodeBuilder::new().create::<S>()?;
    let service_name: ServiceName = name.try_into()?;
    let pubsub = node
        .service_builder(&service_name)
        .publish_subscribe::<u64>()
        .open_or_create()?;
    let event = node
        .service_builder(&service_name)
        .event()
        .open_or_create()?;
    Ok((node, pubsub, event))
}

/// The sender's side: `count` stamped samples, each followed by a wake-up.
fn send_iceoryx2<S: iceoryx2::service::Service>(name: &str, count: usize) -> Result<(), Error> {
    let (_node, pubsub, event) = topic::<S>(name)?;
    let publisher = pubsub.publisher_builder().create()?;
    let notifier = event.notifier_builder().create()?;
    std::thread::sleep(Duration::from_millis(200));
    for _ in 0..count {
        std::thread::sleep(INTERVAL);
        publisher.send_copy(now_ns())?;
        notifier.notify()?;
    }
    Ok(())
}

fn send_socket(path: &str, count: usize) -> Result<(), Error> {
    let mut stream = UnixStream::connect(path)?;
    for _ in 0..count {
        std::thread::sleep(INTERVAL);
        stream.write_all(&now_ns().to_ne_bytes())?;
    }
    Ok(())
}

fn spawn_sender(kind: &str, name: &str) -> Result<Child, Error> {
    Ok(Command::new(std::env::current_exe()?)
        .args(["--peer", kind, name])
        .spawn()?)
}

/// CPU time this process has used (s).
fn cpu_seconds() -> f64 {
    // SAFETY: `usage` is a valid, writable rusage; RUSAGE_SELF always is.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(usage.ru_utime) + t(usage.ru_stime)
}

/// Stamp → taken of every sample after the warm-up (µs), and the CPU the
/// receiver used while waiting (a share of one core).
struct Tally(Vec<f64>, f64, Instant);

impl Tally {
    fn new() -> Self {
        Tally(
            Vec::with_capacity(WARMUP + SAMPLES),
            cpu_seconds(),
            Instant::now(),
        )
    }
    fn take(&mut self, stamp: u64) {
        self.0.push((now_ns().saturating_sub(stamp)) as f64 * 1e-3);
    }
    fn done(&self) -> bool {
        self.0.len() >= WARMUP + SAMPLES
    }
    fn report(mut self, what: &str) {
        let cpu = (cpu_seconds() - self.1) / self.2.elapsed().as_secs_f64();
        let mut v = self.0.split_off(WARMUP.min(self.0.len()));
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() as f64 - 1.0) * q).round() as usize];
        println!(
            "{what:<56} n = {:5}  p50 {:7.2}  p90 {:7.2}  p99 {:7.2}  max {:8.1} µs  CPU {:5.1} %",
            v.len(),
            at(0.5),
            at(0.9),
            at(0.99),
            at(1.0),
            cpu * 100.0
        );
    }
}

/// The receiver's node, subscriber and listener of the topic `name`.
#[allow(clippy::type_complexity)] // the three ports of one receiver
fn receiver<S: iceoryx2::service::Service>(
    name: &str,
) -> Result<
    (
        iceoryx2::node::Node<S>,
        iceoryx2::port::subscriber::Subscriber<S, u64, ()>,
        iceoryx2::port::listener::Listener<S>,
    ),
    Error,
> {
    let (node, pubsub, event) = topic::<S>(name)?;
    let subscriber = pubsub.subscriber_builder().create()?;
    let listener = event.listener_builder().create()?;
    Ok((node, subscriber, listener))
}

/// Wait in a WaitSet on the event's listener, then drain.
fn receive_waitset(name: &str) -> Result<Tally, Error> {
    let (_node, subscriber, listener) = receiver::<ipc::Service>(name)?;
    let waitset = WaitSetBuilder::new().create::<ipc::Service>()?;
    let _guard = waitset.attach_notification(&listener)?;
    let mut sender = spawn_sender("ipc", name)?;
    let mut tally = Tally::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while !tally.done() && Instant::now() < deadline {
        waitset.wait_and_process_once_with_timeout(
            |_| {
                let _ = listener.try_wait(|_| {});
                CallbackProgression::Continue
            },
            Duration::from_millis(100),
        )?;
        while let Some(sample) = subscriber.receive()? {
            tally.take(*sample);
        }
    }
    sender.wait()?;
    Ok(tally)
}

/// Wait by the listener itself (the only way for an event without a file
/// descriptor) with a timeout or blocking, then drain. (A semaphore's timed
/// wait polls: yields, then sleeps of growing length; its blocking wait is
/// `sem_wait`, a futex.)
fn receive_by_listener<S: iceoryx2::service::Service>(
    name: &str,
    kind: &str,
    blocking: bool,
) -> Result<Tally, Error> {
    let (_node, subscriber, listener) = receiver::<S>(name)?;
    let mut sender = spawn_sender(kind, name)?;
    let mut tally = Tally::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while !tally.done() && Instant::now() < deadline {
        if blocking {
            listener.blocking_wait(|_| {})?;
        } else {
            listener.timed_wait(|_| {}, Duration::from_millis(100))?;
        }
        while let Some(sample) = subscriber.receive()? {
            tally.take(*sample);
        }
    }
    sender.wait()?;
    Ok(tally)
}

fn receive_socket(path: &str) -> Result<Tally, Error> {
    let _ = std::fs::remove_file(path);
    let server = UnixListener::bind(path)?;
    let mut sender = spawn_sender("socket", path)?;
    let (mut stream, _) = server.accept()?;
    let mut tally = Tally::new();
    let mut buf = [0u8; 8];
    while !tally.done() {
        stream.read_exact(&mut buf)?;
        tally.take(u64::from_ne_bytes(buf));
    }
    sender.wait()?;
    let _ = std::fs::remove_file(path);
    Ok(tally)
}

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--peer") {
        let (kind, name) = (&args[i + 1], &args[i + 2]);
        let count = WARMUP + SAMPLES;
        return match kind.as_str() {
            "ipc" => send_iceoryx2::<ipc::Service>(name, count),
            "semaphore" => send_iceoryx2::<SemaphoreService>(name, count),
            _ => send_socket(name, count),
        };
    }
    let rounds: usize = std::env::var("ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let pid = std::process::id();
    // A blocking wait has no timeout: a sender that dies must not hang the
    // bench.
    std::thread::spawn(|| {
        std::thread::sleep(Duration::from_secs(600));
        eprintln!("event_wakeup: still running after 600 s, giving up");
        std::process::exit(1);
    });
    println!(
        "stamp → taken, a sample every {} ms, {SAMPLES} samples:",
        INTERVAL.as_millis()
    );
    for round in 0..rounds {
        let name = |kind: &str| format!("sprout-bench-wakeup-{pid}-{round}-{kind}");
        receive_waitset(&name("ws"))?.report("iceoryx2 ipc, Unix-datagram event, WaitSet");
        receive_by_listener::<ipc::Service>(&name("ls"), "ipc", false)?
            .report("iceoryx2 ipc, Unix-datagram event, listener timed wait");
        receive_by_listener::<SemaphoreService>(&name("semt"), "semaphore", false)?
            .report("iceoryx2, shm semaphore event, timed wait (polls)");
        receive_by_listener::<SemaphoreService>(&name("semb"), "semaphore", true)?
            .report("iceoryx2, shm semaphore event, blocking wait (futex)");
        receive_socket(&format!("/tmp/sprout-bench-wakeup-{pid}-{round}.sock"))?
            .report("Unix stream socket, blocking read");
    }
    Ok(())
}
