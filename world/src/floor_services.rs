//! The services of the bench's floor measurement (a ping-pong of one `u64`): the floor
//! opens them, and a bench link (`lbcs-world link --bench-floor`) creates them in its domain
//! before its tunnel starts, so that the tunnel mirrors them with these settings.

use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSub;
use lbcs::error::{Context, Failure};
#[cfg(feature = "tunnel")]
use lbcs::transport;
use lbcs::transport::{Participant, Svc};

pub const PING: &str = "lbcs/bench/ping";
pub const PONG: &str = "lbcs/bench/pong";
pub const MAIN_EVENTS: &str = "lbcs/bench/events/main";
pub const PEER_EVENTS: &str = "lbcs/bench/events/peer";

pub fn channel(node: &Participant, name: &str) -> Result<PubSub<Svc, u64, ()>, Failure> {
    let service_name =
        ServiceName::new(name).or_runtime_with(|| format!("invalid service name `{name}`"))?;
    // Across domains the tunnel has a publisher and a subscriber of its own in each.
    let ports = if node.is_spread_over_hosts() { 2 } else { 1 };
    node.node()
        .service_builder(&service_name)
        .publish_subscribe::<u64>()
        .max_publishers(ports)
        .max_subscribers(ports)
        .history_size(0)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .open_or_create()
        .or_runtime_with(|| format!("cannot open `{name}`"))
}

/// The floor's services, as a bench link creates them in its domain before its tunnel
/// starts (so that the tunnel mirrors them with these settings).
#[cfg(feature = "tunnel")]
pub struct Services {
    _ping: PubSub<Svc, u64, ()>,
    _pong: PubSub<Svc, u64, ()>,
    main_events: transport::EventService,
    peer_events: transport::EventService,
}

#[cfg(feature = "tunnel")]
impl Services {
    pub fn create(node: &Participant) -> Result<Self, Failure> {
        Ok(Services {
            _ping: channel(node, PING)?,
            _pong: channel(node, PONG)?,
            main_events: node.event_service(MAIN_EVENTS)?,
            peer_events: node.event_service(PEER_EVENTS)?,
        })
    }

    /// The inboxes whose notifications the link relays at once.
    pub fn inboxes(&self) -> [&transport::EventService; 2] {
        [&self.main_events, &self.peer_events]
    }
}
