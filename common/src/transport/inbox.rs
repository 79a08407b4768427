//! Inboxes and notifiers: how one process wakes another. An inbox is a listener on its
//! process's event service inside a WaitSet, or its doorbell where the run has doorbells.

use std::time::Duration;

use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;

use super::domain::{Participant, catch_termination_signals};
use super::services::{JOINED_EVENT, RESEND_EVENT};
use super::types::{EventService, Svc};
use crate::doorbell::{Bell, Doorbell, Ringing, Sleep};
use crate::error::{Context, Failure};

/// What a wait ended with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// A notification arrived (or a signal such as SIGCONT interrupted the wait): look again.
    Event,
    Timeout,
    /// SIGINT or SIGTERM.
    Terminate,
}

/// One process's inbox: a listener on its event service inside a WaitSet, so that signals
/// are told apart (termination versus mere interruption), or its doorbell where the run has
/// doorbells (see [`crate::doorbell`]).
pub struct Inbox {
    listener: iceoryx2::port::listener::Listener<Svc>,
    waitset: WaitSet<Svc>,
    bell: Option<Doorbell<'static>>,
    /// The doorbell's rings when the last wait returned: what its caller has looked at.
    seen: std::cell::Cell<u32>,
    /// Agents that announced themselves ([`JOINED_EVENT`] + k) since the last look.
    announced: std::cell::RefCell<Vec<usize>>,
    /// Someone asked for the latest state again ([`RESEND_EVENT`]) since the last look.
    resend_requested: std::cell::Cell<bool>,
    /// Waits that went to sleep in the kernel (see [`Inbox::sleeps`]).
    sleeps: std::cell::Cell<u64>,
}

impl Participant {
    /// The inbox of `bell`'s owner on its event service: it sleeps on the owner's doorbell if
    /// the run has doorbells, else on the iceoryx2 listener.
    pub fn inbox(&self, service: &EventService, bell: Bell) -> Result<Inbox, Failure> {
        Inbox::new(service, self.domain().doorbell(bell))
    }

    /// A notifier for the inbox of `to` (its event service): it rings the inbox's doorbell if
    /// the run has doorbells, else it notifies through iceoryx2 (see [`crate::doorbell`]).
    pub fn notifier(&self, service: &EventService, to: Bell) -> Result<Notifier, Failure> {
        let port = service
            .notifier_builder()
            .create()
            .or_runtime("cannot create notifier")?;
        Ok(Notifier {
            port: Some(port),
            bell: self.domain().doorbell(to),
        })
    }

    /// A notifier for the inbox of `to`, whose event service is `name`. Where the run has
    /// doorbells it is the doorbell alone: the service is not even opened, since an agent
    /// would open one for each of its K − 1 peers, each a service tag and a port tag file in
    /// iceoryx2's root path, and such a notifier cannot carry an event id (only runs spread
    /// over hosts send ids to their peers, and those have no doorbells). Else as
    /// [`Participant::notifier`], with the service to keep.
    pub fn peer_notifier(
        &self,
        name: &str,
        to: Bell,
    ) -> Result<(Notifier, Option<EventService>), Failure> {
        if let Some(bell) = self.domain().doorbell(to) {
            let notifier = Notifier {
                port: None,
                bell: Some(bell),
            };
            return Ok((notifier, None));
        }
        let service = self.event_service(name)?;
        Ok((self.notifier(&service, to)?, Some(service)))
    }
}

impl std::fmt::Debug for Inbox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Inbox")
    }
}

impl Inbox {
    fn new(service: &EventService, bell: Option<Doorbell<'static>>) -> Result<Self, Failure> {
        // Sleeping on a doorbell, only the handler's EINTR reports a termination request.
        catch_termination_signals();
        let listener = service
            .listener_builder()
            .create()
            .or_runtime("cannot create listener")?;
        let waitset = WaitSetBuilder::new()
            .create::<Svc>()
            .or_runtime("cannot create waitset")?;
        Ok(Inbox {
            listener,
            waitset,
            bell,
            seen: std::cell::Cell::new(bell.map_or(0, |b| b.rings())),
            announced: Default::default(),
            resend_requested: Default::default(),
            sleeps: Default::default(),
        })
    }

    /// Attaches the listener to the WaitSet; keep the guard for as long as you wait.
    pub fn attach(&self) -> Result<WaitSetGuard<'_, '_, Svc>, Failure> {
        self.waitset
            .attach_notification(&self.listener)
            .or_runtime("cannot attach listener")
    }

    /// Attaches another file descriptor to the WaitSet: its readiness ends a wait (as
    /// [`Wake::Timeout`]; the owner looks at it then). Keep the guard while you wait.
    pub fn attach_fd<'a>(
        &'a self,
        fd: &'a WatchedFd,
    ) -> Result<WaitSetGuard<'a, 'a, Svc>, Failure> {
        self.waitset
            .attach_notification(fd)
            .or_runtime("cannot attach a file descriptor")
    }

    /// Waits up to `timeout` for a notification and drains every pending one.
    pub fn wait(
        &self,
        guard: &WaitSetGuard<'_, '_, Svc>,
        timeout: Duration,
    ) -> Result<Wake, Failure> {
        if let Some(bell) = self.bell {
            return self.wait_on_bell(bell, timeout);
        }
        // Pending notifications first: no syscall into the reactor when work is waiting. A
        // process that always finds some would then never see a termination request, which
        // only the WaitSet reports: look for one here as well.
        if self.drain()? {
            if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
                return Ok(Wake::Terminate);
            }
            return Ok(Wake::Event);
        }
        let mut woke = false;
        self.sleeps.set(self.sleeps.get() + 1);
        let result = self
            .waitset
            .wait_and_process_once_with_timeout(
                |id| {
                    if id.has_event_from(guard) {
                        woke = true;
                    }
                    CallbackProgression::Continue
                },
                timeout,
            )
            .or_runtime("wait failed")?;
        self.drain()?;
        Ok(match result {
            WaitSetRunResult::TerminationRequest => Wake::Terminate,
            WaitSetRunResult::Interrupt => Wake::Event,
            _ if woke => Wake::Event,
            _ => Wake::Timeout,
        })
    }

    fn wait_on_bell(&self, bell: Doorbell<'static>, timeout: Duration) -> Result<Wake, Failure> {
        let seen = self.seen.get();
        let mut rings = bell.rings();
        let slept = if rings != seen {
            // Rung since the caller last looked: no sleep.
            Sleep::Already
        } else if terminating() {
            return Ok(Wake::Terminate);
        } else if timeout.is_zero() {
            // A look, not a sleep (a host's swarm whose time is up, see the agent's `host`).
            Sleep::TimedOut
        } else {
            let slept = bell.wait(seen, timeout);
            if slept != Sleep::Already {
                self.sleeps.set(self.sleeps.get() + 1);
            }
            rings = bell.rings();
            slept
        };
        // Whatever rang before this read was published before it, so the caller sees it.
        self.seen.set(rings);
        if bell.take_with_id() || slept == Sleep::TimedOut {
            // Notifications with an id come through the listener; at a timeout it is read in
            // any case, so that nothing sent to it could wait longer than that.
            self.drain()?;
        }
        if terminating() {
            return Ok(Wake::Terminate);
        }
        Ok(match slept {
            Sleep::TimedOut if rings == seen => Wake::Timeout,
            _ => Wake::Event,
        })
    }

    /// The doorbell and the rings its owner has looked at, for a process that sleeps for
    /// several inboxes at once (see [`crate::doorbell::wait_any`]); None without doorbells.
    pub fn doorbell_seen(&self) -> Option<(Doorbell<'static>, u32)> {
        self.bell.map(|b| (b, self.seen.get()))
    }

    /// Whether a wait now would end at once: the doorbell rang since the owner last looked,
    /// or a termination request is pending (always true without a doorbell: look).
    pub fn rung(&self) -> bool {
        self.bell.is_none_or(|b| b.rings() != self.seen.get()) || terminating()
    }

    /// Counts a sleep that a process serving several inboxes made for this one.
    pub fn count_sleep(&self) {
        self.sleeps.set(self.sleeps.get() + 1);
    }

    /// How many waits so far went to sleep in the kernel rather than finding a notification
    /// pending: the bench tells the rounds that slept from those that did not by it.
    pub fn sleeps(&self) -> u64 {
        self.sleeps.get()
    }

    /// The swarms whose agents announced themselves since the last call (see
    /// [`JOINED_EVENT`]).
    pub fn take_announced(&self) -> Vec<usize> {
        std::mem::take(&mut *self.announced.borrow_mut())
    }

    /// Whether a process asked for the latest state again since the last call (see
    /// [`RESEND_EVENT`]).
    pub fn take_resend_request(&self) -> bool {
        self.resend_requested.replace(false)
    }

    /// Consumes pending notifications; true if there were any.
    fn drain(&self) -> Result<bool, Failure> {
        let mut any = false;
        let mut announced = self.announced.borrow_mut();
        self.listener
            .try_wait(|id| {
                any = true;
                let id = id.id.as_value();
                if id == RESEND_EVENT {
                    self.resend_requested.set(true);
                } else if let Some(k) = id.checked_sub(JOINED_EVENT)
                    && !announced.contains(&k)
                {
                    announced.push(k);
                }
            })
            .or_runtime("listener failed")?;
        Ok(any)
    }
}

/// A file descriptor of this process that an [`Inbox`] can watch (see [`Inbox::attach_fd`]).
#[derive(Debug)]
pub struct WatchedFd(iceoryx2_bb_posix::file_descriptor::FileDescriptor);

impl WatchedFd {
    /// Takes ownership of `fd` (closed on drop); None if it is not an open descriptor.
    pub fn new(fd: i32) -> Option<Self> {
        iceoryx2_bb_posix::file_descriptor::FileDescriptor::new(fd).map(WatchedFd)
    }

    pub fn raw(&self) -> i32 {
        // SAFETY: the descriptor stays owned by self; callers only read from it.
        unsafe { self.0.native_handle() }
    }
}

impl iceoryx2_bb_posix::file_descriptor::FileDescriptorBased for WatchedFd {
    fn file_descriptor(&self) -> &iceoryx2_bb_posix::file_descriptor::FileDescriptor {
        &self.0
    }
}

impl iceoryx2_bb_posix::file_descriptor_set::SynchronousMultiplexing for WatchedFd {}

/// Wakes another process's inbox.
pub struct Notifier {
    /// None for a doorbell alone (see [`Participant::peer_notifier`]).
    port: Option<iceoryx2::port::notifier::Notifier<Svc>>,
    bell: Option<Doorbell<'static>>,
}

impl std::fmt::Debug for Notifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.bell.is_some() {
            "Notifier(doorbell)"
        } else {
            "Notifier(iceoryx2)"
        })
    }
}

impl Notifier {
    /// "Look again": the inbox's owner re-reads what it waits for.
    pub fn notify(&self) {
        match (self.bell, &self.port) {
            (Some(bell), _) => bell.ring(),
            // A failed notification (its listener is gone) is noticed by the supervision.
            (None, Some(port)) => {
                let _ = port.notify();
            }
            (None, None) => {}
        }
    }

    /// "Look again" to every inbox of `notifiers`: where they are agents' doorbells, every
    /// sleeping owner is woken with one syscall (see [`Ringing`]).
    pub fn notify_all<'n>(notifiers: impl IntoIterator<Item = &'n Notifier>) {
        let mut ringing = Ringing::default();
        for n in notifiers {
            match n.bell {
                Some(bell) => ringing.ring(bell),
                None => n.notify(),
            }
        }
        ringing.wake();
    }

    /// A notification with event id `id` ([`RESEND_EVENT`], [`JOINED_EVENT`] + k); a
    /// doorbell alone only rings (see [`Participant::peer_notifier`]).
    pub fn notify_with_id(&self, id: usize) {
        let Some(port) = &self.port else {
            self.notify();
            return;
        };
        let _ = port.notify_with_custom_event_id(EventId::new(id));
        if let Some(bell) = self.bell {
            bell.ring_with_id();
        }
    }
}

/// Whether a termination signal (SIGINT, SIGTERM) is pending: every wait ends on it.
fn terminating() -> bool {
    iceoryx2_bb_posix::signal::SignalHandler::termination_requested()
}
