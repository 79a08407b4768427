//! The iceoryx2 types of a run's ports, named once.

use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::protocol::{
    Clock, Individual, InputsHeader, PeerInput, Progress, StateHeader, TrialHeader,
};

pub type Svc = ipc::Service;
pub type StateService = publish_subscribe::PortFactory<Svc, [Individual], StateHeader>;
pub type TrialService = publish_subscribe::PortFactory<Svc, [Individual], TrialHeader>;
pub type TrialPublisher = iceoryx2::port::publisher::Publisher<Svc, [Individual], TrialHeader>;
pub type TrialSubscriber = iceoryx2::port::subscriber::Subscriber<Svc, [Individual], TrialHeader>;
pub type StateSubscriber = iceoryx2::port::subscriber::Subscriber<Svc, [Individual], StateHeader>;
pub type InputsService = publish_subscribe::PortFactory<Svc, [PeerInput], InputsHeader>;
pub type InputsPublisher = iceoryx2::port::publisher::Publisher<Svc, [PeerInput], InputsHeader>;
pub type InputsSubscriber = iceoryx2::port::subscriber::Subscriber<Svc, [PeerInput], InputsHeader>;
pub type ClockService = publish_subscribe::PortFactory<Svc, Clock, ()>;
pub type ProgressService = publish_subscribe::PortFactory<Svc, Progress, ()>;
pub type ScenarioService = publish_subscribe::PortFactory<Svc, [u8], ()>;
pub type EventService = event::PortFactory<Svc>;
/// A loaned state sample before its payload is written, and after.
pub type StateSampleUninit = iceoryx2::sample_mut_uninit::SampleMutUninit<
    Svc,
    [std::mem::MaybeUninit<Individual>],
    StateHeader,
>;
pub type StateSample = iceoryx2::sample_mut::SampleMut<Svc, [Individual], StateHeader>;
