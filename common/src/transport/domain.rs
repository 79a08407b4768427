//! A run's iceoryx2 domain and this process's node in it.

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

use super::leftovers::ICEORYX2_ROOT_PATH;
use super::types::Svc;
use crate::board::{StateBoard, counts_on_board};
use crate::cli::{validate_domain, validate_run_id};
use crate::doorbell::{Arrivals, Bell, Doorbell, Doorbells};
use crate::error::{Context, Failure};
use crate::protocol::fnv1a;

/// Name of the world's node; agents and the monitor watch for it to know the world is alive.
pub const WORLD_NODE: &str = "lbcs-world";
pub const MONITOR_NODE: &str = "lbcs-monitor";

pub fn agent_node(k: usize) -> String {
    format!("lbcs-agent-{k}")
}

/// How the inboxes of a run are woken: through iceoryx2's event services, or through the
/// doorbell page its world handed to every process it spawned on one host (see
/// [`crate::doorbell`]). The page lives as long as the process.
#[derive(Debug, Clone, Copy)]
pub enum Wakeups {
    Events,
    Doorbells(&'static Doorbells),
}

impl Wakeups {
    /// The doorbell page a parent handed to this process (see [`crate::doorbell::ENV`]), else
    /// iceoryx2's events.
    pub fn inherited() -> Result<Wakeups, Failure> {
        Ok(match Doorbells::inherited()? {
            Some(page) => Wakeups::Doorbells(Box::leak(Box::new(page))),
            None => Wakeups::Events,
        })
    }

    /// A fresh doorbell page for the processes this one spawns (see [`Doorbells::fd`]), with
    /// room for the state board of swarms of `board` individuals each, if any (see
    /// [`crate::board::counts_on_board`]).
    pub fn fresh_doorbells(board: Option<&[usize]>) -> Result<Wakeups, Failure> {
        let board_bytes = board.map_or(0, crate::board::bytes_for);
        Ok(Wakeups::Doorbells(Box::leak(Box::new(Doorbells::create(
            board_bytes,
        )?))))
    }

    pub fn doorbells(&self) -> Option<&'static Doorbells> {
        match *self {
            Wakeups::Events => None,
            Wakeups::Doorbells(page) => Some(page),
        }
    }
}

/// One iceoryx2 domain of a run: everything the run creates in /dev/shm and under iceoryx2's
/// root path carries its prefix. A run on one host has one domain; a run spread over hosts has
/// one per host, each named, which `lbcs-world link` joins to the others. A process of a
/// spread run opens every service differently: the tunnel needs a publisher slot of its own
/// on every service, no node crosses a tunnel (liveness goes by deadlines), and no history
/// crosses either (joining goes by announcements).
#[derive(Debug, Clone)]
pub struct Domain {
    run_id: String,
    /// The prefix of everything the domain creates (see [`prefix_for`]).
    prefix: String,
    config: Config,
    spread_over_hosts: bool,
    wakeups: Wakeups,
    /// The run's swarm count once this process knows it (0 before): the run's shared
    /// services are sized from it (see [`Participant::participants`]).
    swarms: usize,
}

impl Domain {
    /// The domain of run `run_id` on this host; `host` names it in a run spread over hosts
    /// (`--domain`). Checks both names as the command line gave them. Wakes through iceoryx2's
    /// events until [`Domain::with_wakeups`] says otherwise.
    pub fn new(run_id: &str, host: Option<&str>) -> Result<Domain, Failure> {
        validate_run_id(run_id)?;
        if let Some(h) = host {
            validate_domain(h)?;
        }
        Ok(Domain {
            run_id: run_id.to_string(),
            prefix: prefix_for(run_id, host),
            config: config_for(run_id, host)?,
            spread_over_hosts: host.is_some(),
            wakeups: Wakeups::Events,
            swarms: 0,
        })
    }

    /// The same domain, for a run of `swarms` swarms: the services this process creates or
    /// opens from now on admit all of that run's processes.
    pub fn with_swarms(mut self, swarms: usize) -> Domain {
        self.swarms = swarms;
        self
    }

    pub fn swarms(&self) -> usize {
        self.swarms
    }

    /// The same domain, as a part of a run spread over hosts although it has no name of its
    /// own (the bench's tunnel row, tests of a link's services).
    pub fn spread_over_hosts(mut self) -> Domain {
        self.spread_over_hosts = true;
        self
    }

    /// The same domain, woken as `wakeups` says. A run spread over hosts never rings
    /// doorbells: the tunnel carries iceoryx2's notifications only.
    pub fn with_wakeups(mut self, wakeups: Wakeups) -> Domain {
        self.wakeups = wakeups;
        self
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// The prefix of everything the domain creates (see [`prefix_for`]).
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn is_spread_over_hosts(&self) -> bool {
        self.spread_over_hosts
    }

    pub fn wakeups(&self) -> Wakeups {
        self.wakeups
    }

    /// The doorbell of `bell`'s owner, if this domain rings doorbells.
    pub(super) fn doorbell(&self, bell: Bell) -> Option<Doorbell<'static>> {
        self.one_host_page().and_then(|page| page.get(bell))
    }

    /// The round barrier of the domain's lockstep, if its processes share a doorbell page (see
    /// [`crate::doorbell::Arrivals`]).
    pub fn round_barrier(&self) -> Option<Arrivals<'static>> {
        self.one_host_page().map(Doorbells::arrivals)
    }

    /// The state board of the run's lockstep, if its processes share a doorbell page and the
    /// run puts its states on one (see [`crate::board`]): a process's peers then read its
    /// states there, and it theirs.
    pub fn state_board(
        &self,
        r: &crate::scenario::Resolved,
    ) -> Result<Option<StateBoard>, Failure> {
        let Some((page, counts)) = self.board_page(r) else {
            return Ok(None);
        };
        let (base, len) = page.board_region();
        // SAFETY: the region follows the doorbells in the page this process keeps mapped for
        // its life; its world created it zeroed, and only boards access it.
        unsafe { StateBoard::over(base, len, &counts) }.map(Some)
    }

    /// Whether the run's agents exchange their states on a board (see
    /// [`Domain::state_board`]) rather than subscribe to each other.
    pub fn has_state_board(&self, r: &crate::scenario::Resolved) -> bool {
        self.board_page(r).is_some()
    }

    /// The page that holds the run's state board, and the board's swarm sizes, if it has one.
    fn board_page(
        &self,
        r: &crate::scenario::Resolved,
    ) -> Option<(&'static Doorbells, Vec<usize>)> {
        Some((self.one_host_page()?, counts_on_board(r)?))
    }

    /// The doorbell page the processes of a run on one host share, if any.
    fn one_host_page(&self) -> Option<&'static Doorbells> {
        match self.spread_over_hosts {
            true => None,
            false => self.wakeups.doorbells(),
        }
    }

    /// Whether a live node of that name exists in the domain (dead ones are cleaned up on
    /// the way).
    pub fn node_alive(&self, name: &str) -> bool {
        node_alive(&self.config, name)
    }

    /// Removes the stale resources of every dead node of the domain; returns how many.
    pub fn cleanup_dead_nodes(&self) -> usize {
        cleanup_dead_nodes(&self.config)
    }
}

/// This process in a run's domain: its iceoryx2 node and the domain's settings, from which
/// it opens services, inboxes and notifiers (see [`super::services`]).
#[derive(Debug)]
pub struct Participant {
    node: Node<Svc>,
    domain: Domain,
}

impl Participant {
    /// Enters `domain` as the node `name`. iceoryx2's own handling of SIGINT/SIGTERM stays
    /// on: waits report a termination request, which every process turns into an orderly stop.
    pub fn new(domain: &Domain, name: &str) -> Result<Participant, Failure> {
        let node_name = NodeName::new(name).or_runtime_with(|| format!("node name `{name}`"))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&domain.config)
            .create::<Svc>()
            .map_err(|e| {
                super::owners::refusal(&domain.run_id, &domain.prefix).unwrap_or_else(|| {
                    Failure::runtime(format!("cannot create iceoryx2 node `{name}`: {e:?}"))
                })
            })?;
        Ok(Participant {
            node,
            domain: domain.clone(),
        })
    }

    /// How every lbcs process but the world starts: its files private to its user, the run
    /// id and domain name checked, the doorbell page its parent handed down (if any), and its
    /// node in the run's domain.
    pub fn start(run_id: &str, host: Option<&str>, name: &str) -> Result<Participant, Failure> {
        crate::cli::private_files();
        let domain = Domain::new(run_id, host)?.with_wakeups(Wakeups::inherited()?);
        Participant::new(&domain, name)
    }

    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// The node alone, for a part of iceoryx2 that takes one (a link's tunnel).
    pub fn into_node(self) -> Node<Svc> {
        self.node
    }

    pub fn domain(&self) -> &Domain {
        &self.domain
    }

    /// This process has learnt that its run has `swarms` swarms (from the scenario the world
    /// published): the services it opens from now on are sized for all of the run's
    /// processes.
    pub fn knows_swarms(&mut self, swarms: usize) {
        self.domain.swarms = swarms;
    }

    pub fn is_spread_over_hosts(&self) -> bool {
        self.domain.spread_over_hosts
    }
}

/// iceoryx2 prefix of a run: everything the run creates in /dev/shm and under iceoryx2's root
/// path starts with it. A run spread over hosts has one domain per host, each named (see
/// [`Domain`]); the name joins the prefix so that two domains of one run can share
/// a machine (the tests do).
pub fn prefix_for(run_id: &str, domain: Option<&str>) -> String {
    let hash = fnv1a(run_id.as_bytes());
    match domain {
        None => format!("lbcs_{hash:016x}_"),
        Some(d) => format!("lbcs_{hash:016x}_{d}_"),
    }
}

/// The iceoryx2 configuration of a run's domain: the defaults with the domain's prefix.
fn config_for(run_id: &str, domain: Option<&str>) -> Result<Config, Failure> {
    let mut cfg = config_with_prefix(&prefix_for(run_id, domain)).map_err(|e| {
        Failure::bad_input(format!(
            "error: run id `{run_id}` gives no valid iceoryx2 prefix: {e:?}"
        ))
    })?;
    cfg.defaults
        .publish_subscribe
        .subscriber_expired_connection_buffer = EXPIRED_CONNECTIONS;
    // By default iceoryx2 cleans up dead nodes at every service open, node creation and node
    // destruction, and each cleanup reads the details of every node of the domain (a TOML
    // file of the node's whole configuration each, formatted three times over for messages
    // that are never shown). At every open an agent read the K + 2 nodes of 2K services: 2K³
    // files, 12 s of CPU at K = 32. At creation and destruction it is K² reads per run: at
    // K = 64 a run of one step spent 1.7–1.8 s of user CPU, 0.7–0.8 s without them. lbcs
    // cleans up where a dead node's ports are in the way, and only there: the world at its
    // start and before every restart, a successor agent as it takes over, a link at every
    // discovery; a process that finds its world gone removes the world's node on the way
    // (`node_alive`), and the world clears its whole domain at its end.
    cfg.global.service.cleanup_dead_nodes_on_open = false;
    cfg.global.node.cleanup_dead_nodes_on_creation = false;
    cfg.global.node.cleanup_dead_nodes_on_destruction = false;
    Ok(cfg)
}

/// iceoryx2's default configuration with `prefix` and lbcs's root path
/// ([`ICEORYX2_ROOT_PATH`]): enough to list a domain's nodes and clean up after them (see
/// [`super::cleanup`]), which is all a process that only has the prefix can do with a domain.
pub(super) fn config_with_prefix(prefix: &str) -> Result<Config, SemanticStringError> {
    let mut cfg = Config::default();
    cfg.global.prefix = FileName::new(prefix.as_bytes())?;
    cfg.global
        .set_root_path(&Path::new(ICEORYX2_ROOT_PATH.as_bytes())?);
    Ok(cfg)
}

/// Connections a subscriber keeps after their publisher left, until it has read what they
/// still hold. A state service has one publisher, so each is a restart of its agent that the
/// subscriber has not read past yet; the supervision restarts an agent only once it is found
/// dead, and its successor publishes only after its start-up, so a live subscriber reads in
/// between (a lost state would not pass unseen: `receive_label` refuses a gap). Beyond this
/// many, iceoryx2 first drops connections with nothing left to read. Its default of 128 made
/// every `receive` scan 129 slots: at 8 individuals an eighth of a bench peer's instructions
/// a round (callgrind: 4,190 → 3,700, of which `receive_label` 1,315 → 802).
pub const EXPIRED_CONNECTIONS: usize = 8;

/// Installs iceoryx2's handling of SIGINT and SIGTERM now (it turns them into a termination
/// request that waits report) rather than at the first wait: for a process that may take a
/// while before it waits (`lbcs-world link` opening its Zenoh session).
pub fn catch_termination_signals() {
    // Installs the handler as a side effect; no signal can be pending this early.
    let _ = iceoryx2_bb_posix::signal::SignalHandler::termination_requested();
}

/// Whether a live node of that name exists in the domain (dead ones are cleaned up on the way).
pub fn node_alive(cfg: &Config, name: &str) -> bool {
    let mut alive = false;
    let _ = Node::<Svc>::list(cfg, |state| {
        match state {
            NodeState::Alive(view) => {
                if view
                    .details()
                    .as_ref()
                    .is_some_and(|d| d.name().as_str() == name)
                {
                    alive = true;
                    return CallbackProgression::Stop;
                }
            }
            NodeState::Dead(view) => {
                let _ = view.try_remove_stale_resources();
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    });
    alive
}

/// Removes the stale resources of every dead node of the domain; returns how many it removed.
pub fn cleanup_dead_nodes(cfg: &Config) -> usize {
    let mut removed = 0;
    let _ = Node::<Svc>::list(cfg, |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            removed += 1;
        }
        CallbackProgression::Continue
    });
    removed
}
