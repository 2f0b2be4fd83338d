//! Publishers and subscribers of one topic, each with its event half.

use core::fmt;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::msg::{Message, Topic, now_ns};

use super::*;

/// Sends `M` on its topic and wakes the subscribers.
pub struct Publisher<M: Message> {
    // Ports first: fields drop in declaration order, ports before services.
    pub(super) publisher: IoxPublisher<Ipc, M, ()>,
    pub(super) notifier: Notifier<Ipc>,
    pub(super) _service: PubSubFactory<Ipc, M, ()>,
    pub(super) _event: EventFactory<Ipc>,
}

impl<M: Message> fmt::Debug for Publisher<M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Publisher")
            .field("topic", &M::TOPIC)
            .finish_non_exhaustive()
    }
}

impl<M: Message> Publisher<M> {
    /// Copy `msg` into shared memory, set its `stamp_ns` to `now_ns()` just
    /// before sending, send, then notify the topic's event service. Returns
    /// the stamp. Adds no allocation of its own (iceoryx2 0.10 allocates one
    /// small `Arc` per loaned sample internally).
    ///
    /// A `Notify` error means the message *was* sent but subscribers blocked
    /// in `wait` may only see it at their timeout.
    pub fn publish(&self, msg: &M) -> Result<u64, LinkError> {
        self.loan()?.publish(msg)
    }

    /// Send `msg` with its `stamp_ns` as given, instead of "now", then
    /// notify: for a gateway that forwards a message from another machine
    /// and keeps its age (`stamp_ns` = now − age in this machine's clock), so
    /// readers here judge its freshness as they would a local one.
    pub fn publish_stamped(&self, msg: &M) -> Result<(), LinkError> {
        self.loan()?.send(msg, None).map(|_| ())
    }

    /// Take a shared-memory slot now and fill and send it later: a control
    /// loop loans in its preparation phase, so its feedback phase (state in
    /// → input out) does not pay for the allocation (slow with cold caches,
    /// after a sleep). Dropping the loan returns the slot unsent.
    pub fn loan(&self) -> Result<Loan<'_, M>, LinkError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|source| LinkError::Loan {
                topic: M::TOPIC,
                source,
            })?;
        Ok(Loan {
            sample,
            notifier: &self.notifier,
        })
    }

    /// Connect to subscribers that appeared since the last publish and
    /// deliver the history (the newest message) to them. `publish` does this
    /// itself; call it from a publisher that stays quiet for long.
    pub fn update_connections(&self) -> Result<(), LinkError> {
        self.publisher
            .update_connections()
            .map_err(|e| LinkError::Send {
                topic: M::TOPIC,
                source: SendError::ConnectionError(e),
            })
    }
}

/// A loaned, not yet written message slot of a [`Publisher`] (see
/// [`Publisher::loan`]).
pub struct Loan<'p, M: Message> {
    sample: SampleMutUninit<Ipc, core::mem::MaybeUninit<M>, ()>,
    notifier: &'p Notifier<Ipc>,
}

impl<M: Message> fmt::Debug for Loan<'_, M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Loan")
            .field("topic", &M::TOPIC)
            .finish_non_exhaustive()
    }
}

impl<M: Message> Loan<'_, M> {
    /// Copy `msg` into the slot, set its `stamp_ns` to `now_ns()` just
    /// before sending, send, then notify the topic's event service. Returns
    /// the stamp.
    pub fn publish(self, msg: &M) -> Result<u64, LinkError> {
        self.send(msg, Some(now_ns()))
    }

    /// Send `msg` with `stamp_ns` set to `stamp` (or as given when `None`),
    /// count it, then notify. Returns the stamp sent.
    fn send(self, msg: &M, stamp: Option<u64>) -> Result<u64, LinkError> {
        let topic = M::TOPIC;
        let mut sample = self.sample.write_payload(*msg);
        if let Some(stamp) = stamp {
            sample.payload_mut().set_stamp_ns(stamp);
        }
        let stamp = sample.payload().stamp_ns();
        sample
            .send()
            .map_err(|source| LinkError::Send { topic, source })?;
        PUBLISHED[topic_index(topic)].fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        self.notifier
            .notify()
            .map_err(|source| LinkError::Notify { topic, source })?;
        Ok(stamp)
    }
}

/// Messages this process sent, per topic (for the end-of-run log line).
static PUBLISHED: [std::sync::atomic::AtomicU64; Topic::ALL.len()] =
    [const { std::sync::atomic::AtomicU64::new(0) }; Topic::ALL.len()];

fn topic_index(topic: Topic) -> usize {
    match topic {
        Topic::State => 0,
        Topic::Input => 1,
        Topic::Reference => 2,
        Topic::Plan => 3,
        Topic::GrowthPlan => 4,
        Topic::Goal => 5,
        Topic::Estimate => 6,
    }
}

/// How many messages on `topic` this process has published so far.
pub fn published(topic: Topic) -> u64 {
    PUBLISHED[topic_index(topic)].load(std::sync::atomic::Ordering::Relaxed)
}

/// Receives `M` from its topic; can sleep until a message arrives.
///
/// Implements iceoryx2's `SynchronousMultiplexing` through its event
/// listener, so several subscribers can be attached to one `WaitSet`
/// (`waitset.attach_notification(&sub)`); after the WaitSet wakes, call
/// [`Subscriber::latest`] and [`Subscriber::clear_wakeups`].
pub struct Subscriber<M: Message> {
    pub(super) subscriber: IoxSubscriber<Ipc, M, ()>,
    pub(super) listener: Listener<Ipc>,
    pub(super) _service: PubSubFactory<Ipc, M, ()>,
    pub(super) _event: EventFactory<Ipc>,
}

impl<M: Message> fmt::Debug for Subscriber<M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Subscriber")
            .field("topic", &M::TOPIC)
            .finish_non_exhaustive()
    }
}

impl<M: Message> Subscriber<M> {
    /// The oldest unread sample, still in shared memory.
    fn receive(&self) -> Result<Option<Sample<Ipc, M, ()>>, LinkError> {
        self.subscriber
            .receive()
            .map_err(|source| LinkError::Receive {
                topic: M::TOPIC,
                source,
            })
    }

    /// The oldest unread message, if any (FIFO; for recorders that want
    /// every message). Does not allocate.
    pub fn next(&self) -> Result<Option<M>, LinkError> {
        Ok(self.receive()?.map(|s| *s.payload()))
    }

    /// Drain the queue and return the newest message (`None` if nothing new
    /// arrived since the last call). Does not allocate; only the newest
    /// sample is copied out.
    pub fn latest(&self) -> Result<Option<M>, LinkError> {
        let mut newest = None;
        while let Some(sample) = self.receive()? {
            newest = Some(sample);
        }
        Ok(newest.map(|s| *s.payload()))
    }

    /// The newest message, waiting up to `timeout` for one to arrive if none
    /// is queued; `Ok(None)` when the timeout passes. Sleeps on the paired
    /// event listener (no polling); a wake-up without a new message goes back
    /// to sleep for the remaining time. `Duration::MAX` waits forever. Does
    /// not allocate.
    pub fn wait(&self, timeout: Duration) -> Result<Option<M>, LinkError> {
        self.wait_for(timeout, Self::latest)
    }

    /// Like [`Subscriber::wait`] but returns the oldest unread message.
    pub fn wait_next(&self, timeout: Duration) -> Result<Option<M>, LinkError> {
        self.wait_for(timeout, Self::next)
    }

    fn wait_for(
        &self,
        timeout: Duration,
        take: impl Fn(&Self) -> Result<Option<M>, LinkError>,
    ) -> Result<Option<M>, LinkError> {
        // Far enough for "forever" (a loop iteration re-arms it).
        const FOREVER_NS: u64 = 3600 * 1_000_000_000;
        let timeout_ns = u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX);
        let deadline_ns = now_ns().saturating_add(timeout_ns);
        loop {
            let until = if timeout == Duration::MAX {
                now_ns().saturating_add(FOREVER_NS)
            } else {
                deadline_ns
            };
            match self.wait_until(until, u64::MAX, &mut |s: &Self| take(s))? {
                Some(m) => return Ok(Some(m)),
                None if timeout != Duration::MAX => return Ok(None),
                None => {}
            }
        }
    }

    /// The newest message, waiting until it arrives or until `deadline_ns`
    /// (CLOCK_MONOTONIC) passes: asleep until `spin_from_ns`, busy-polling
    /// from then on (`u64::MAX`: asleep throughout, `0`: busy-polling
    /// throughout). `Ok(None)` at the deadline; SIGINT/SIGTERM give
    /// `Interrupted`. Does not allocate.
    ///
    /// It sleeps in `ppoll` on the listener's descriptor (an hrtimer, ns
    /// resolution), not in iceoryx2 0.10's `Listener::timed_wait`: that
    /// sleeps in a socket receive whose timeout (`SO_RCVTIMEO`) the kernel
    /// rounds up to whole jiffies and reads a timeout under 1 µs as
    /// "forever".
    pub fn latest_until(
        &self,
        deadline_ns: u64,
        spin_from_ns: u64,
    ) -> Result<Option<M>, LinkError> {
        self.wait_until(deadline_ns, spin_from_ns, &mut Self::latest)
    }

    /// Like [`Subscriber::latest_until`], but every queued message is shown
    /// to `admit` in order and the newest it admits is returned: a reader
    /// that must not lose a peer's message to a later one it will refuse
    /// (the plant's takeover rule) sees them all. Does not allocate.
    pub fn latest_admitted_until(
        &self,
        deadline_ns: u64,
        spin_from_ns: u64,
        admit: &mut impl FnMut(&M) -> bool,
    ) -> Result<Option<M>, LinkError> {
        self.wait_until(deadline_ns, spin_from_ns, &mut |s: &Self| {
            let mut newest = None;
            while let Some(sample) = s.receive()? {
                if admit(sample.payload()) {
                    newest = Some(*sample.payload());
                }
            }
            Ok(newest)
        })
    }

    fn wait_until(
        &self,
        deadline_ns: u64,
        spin_from_ns: u64,
        take: &mut impl FnMut(&Self) -> Result<Option<M>, LinkError>,
    ) -> Result<Option<M>, LinkError> {
        let topic = M::TOPIC;
        // SAFETY: the descriptor stays owned by the listener, which
        // outlives this call; it is only polled here.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        let sleep_until = spin_from_ns.min(deadline_ns);
        loop {
            if let Some(m) = take(self)? {
                return Ok(Some(m));
            }
            let now = now_ns();
            if now >= deadline_ns {
                return Ok(None);
            }
            if now >= sleep_until {
                // Busy-poll: no wake-up latency and no timer jitter.
                std::hint::spin_loop();
                continue;
            }
            let left = sleep_until - now;
            let timeout = libc::timespec {
                tv_sec: (left / 1_000_000_000) as libc::time_t,
                tv_nsec: (left % 1_000_000_000) as libc::c_long,
            };
            let mut pfd = libc::pollfd {
                fd,
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd, a valid timespec, no signal mask
            // change.
            let rc = unsafe { libc::ppoll(&mut pfd, 1, &timeout, std::ptr::null()) };
            if rc > 0 {
                // Consume the notifications, then look for the sample again
                // (it was sent before the notification, so it is visible).
                self.clear_wakeups()?;
            } else if rc < 0 {
                let e = std::io::Error::last_os_error();
                if e.kind() != std::io::ErrorKind::Interrupted {
                    return Err(LinkError::Poll { topic, source: e });
                }
                // Only SIGINT/SIGTERM end a wait; any other signal that
                // interrupted the sleep (e.g. a child exiting) is retried.
                if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
                    return Err(LinkError::Interrupted { topic });
                }
            }
        }
    }

    /// Whether unread messages are queued.
    pub fn has_pending(&self) -> Result<bool, LinkError> {
        self.subscriber
            .has_samples()
            .map_err(|e| LinkError::Receive {
                topic: M::TOPIC,
                source: ReceiveError::ConnectionFailure(e),
            })
    }

    /// Consume pending wake-up notifications without blocking (after a
    /// `WaitSet` woke on this subscriber); returns how many there were.
    pub fn clear_wakeups(&self) -> Result<u64, LinkError> {
        self.listener
            .try_wait(|_| {})
            .map_err(|source| LinkError::Wait {
                topic: M::TOPIC,
                source,
            })
    }

    /// The event listener this subscriber sleeps on.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }
}

impl<M: Message> FileDescriptorBased for Subscriber<M> {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.listener.file_descriptor()
    }
}

impl<M: Message> SynchronousMultiplexing for Subscriber<M> {}

/// A subscriber for a reader that polls (a recorder, a viewer, a bridge to
/// another middleware): no event listener, so a publisher's notification
/// goes only to the loop's own waiting readers. Every listener is one more
/// datagram the publisher sends on the loop's path, per message; a tap
/// costs the publisher only its queue.
pub struct Tap<M: Message> {
    pub(super) subscriber: IoxSubscriber<Ipc, M, ()>,
    pub(super) _service: PubSubFactory<Ipc, M, ()>,
}

impl<M: Message> fmt::Debug for Tap<M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Tap")
            .field("topic", &M::TOPIC)
            .finish_non_exhaustive()
    }
}

impl<M: Message> Tap<M> {
    /// The oldest unread message, if any. Does not allocate.
    pub fn next(&self) -> Result<Option<M>, LinkError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(|source| LinkError::Receive {
                topic: M::TOPIC,
                source,
            })?;
        Ok(sample.map(|s| *s.payload()))
    }

    /// Drain the queue and return the newest message. Does not allocate.
    pub fn latest(&self) -> Result<Option<M>, LinkError> {
        let mut newest = None;
        while let Some(m) = self.next()? {
            newest = Some(m);
        }
        Ok(newest)
    }
}

/// What a [`Subscriber`] and a [`Tap`] share: reading the queue in order,
/// for code that drains either.
pub trait Reader<M: Message> {
    /// The oldest unread message, if any. Does not allocate.
    fn next_message(&self) -> Result<Option<M>, LinkError>;
}

impl<M: Message> Reader<M> for Subscriber<M> {
    fn next_message(&self) -> Result<Option<M>, LinkError> {
        self.next()
    }
}

impl<M: Message> Reader<M> for Tap<M> {
    fn next_message(&self) -> Result<Option<M>, LinkError> {
        self.next()
    }
}
