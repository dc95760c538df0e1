//! The iceoryx2 services of one vehicle, opened with the same quality of service by the daemon
//! and by every client, so that whichever starts first creates them.

use iceoryx2::port::event_id::EventId;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use leash_contract::contract::{Diagnostics, FilteredCommand, NominalCommand, VehicleState};
use leash_contract::service_names::{ServiceNames, VehicleId};

/// A publish-subscribe service of payload `T`.
pub type PubSub<T> = publish_subscribe::PortFactory<ipc::Service, T, ()>;
/// An event service.
pub type EventService = event::PortFactory<ipc::Service>;

/// Event ids on the paired event services.
pub mod event_ids {
    use super::EventId;
    /// A sample was published on the paired publish-subscribe service.
    pub const SAMPLE: EventId = EventId::new(1);
    /// A notifier was created (a peer came).
    pub const PEER_CAME: EventId = EventId::new(2);
    /// A notifier was dropped (a peer left cleanly).
    pub const PEER_LEFT: EventId = EventId::new(3);
    /// A notifier's process died (found by dead-node cleanup).
    pub const PEER_DEAD: EventId = EventId::new(4);
}

/// Samples a subscriber of nominal or filtered commands can hold before the oldest is overwritten.
pub const COMMAND_BUFFER: usize = 64;
/// Samples a state subscriber may hold: the daemon keeps only the freshest (its subscriber asks
/// for [`DAEMON_STATE_BUFFER`]); a recorder needs room to fall a few milliseconds behind.
pub const STATE_BUFFER: usize = 64;
/// The daemon's own state buffer: it uses the freshest state only.
pub const DAEMON_STATE_BUFFER: usize = 4;
/// Diagnostics samples a subscriber holds (one every summary period).
pub const DIAGNOSTICS_BUFFER: usize = 4;
/// Subscribers per topic (the autopilot, the daemon, recorders, `stats`).
pub const MAX_SUBSCRIBERS: usize = 8;

/// Why a service could not be opened.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("iceoryx2 service {service}: {message}")]
pub struct TransportError {
    /// The service name.
    pub service: String,
    /// What iceoryx2 reported.
    pub message: String,
}

impl TransportError {
    /// Wraps an iceoryx2 error of `service`.
    pub fn new(service: &str, err: impl std::fmt::Debug) -> Self {
        Self {
            service: service.to_owned(),
            message: format!("{err:?}"),
        }
    }
}

fn service_name(name: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(name).map_err(|e| TransportError::new(name, e))
}

fn pubsub<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
    buffer: usize,
    history: usize,
) -> Result<PubSub<T>, TransportError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .max_publishers(1) // the single-writer rule
        .max_subscribers(MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(buffer)
        .history_size(history)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| TransportError::new(name, e))
}

fn event_service(node: &Node<ipc::Service>, pubsub: &str) -> Result<EventService, TransportError> {
    let name = ServiceNames::event_of(pubsub);
    node.service_builder(&service_name(&name)?)
        .event()
        .max_notifiers(MAX_SUBSCRIBERS)
        .max_listeners(MAX_SUBSCRIBERS)
        .notifier_created_event(event_ids::PEER_CAME)
        .notifier_dropped_event(event_ids::PEER_LEFT)
        .notifier_dead_event(event_ids::PEER_DEAD)
        .open_or_create()
        .map_err(|e| TransportError::new(&name, e))
}

/// All services of one vehicle.
#[derive(Debug)]
pub struct VehicleServices {
    /// The vehicle.
    pub vehicle: VehicleId,
    /// The names.
    pub names: ServiceNames,
    /// Autopilot → daemon state samples.
    pub state: PubSub<VehicleState>,
    /// Paired with `state`.
    pub state_event: EventService,
    /// Autopilot → daemon nominal commands.
    pub nominal: PubSub<NominalCommand>,
    /// Paired with `nominal`.
    pub nominal_event: EventService,
    /// Daemon → autopilot filtered commands.
    pub filtered: PubSub<FilteredCommand>,
    /// Paired with `filtered`.
    pub filtered_event: EventService,
    /// Daemon → tools diagnostics (history 1: a late `stats` sees the last sample).
    pub diagnostics: PubSub<Diagnostics>,
}

impl VehicleServices {
    /// Opens the services of `vehicle`, creating those that do not exist yet.
    pub fn open_or_create(
        node: &Node<ipc::Service>,
        vehicle: &VehicleId,
    ) -> Result<Self, TransportError> {
        let names = ServiceNames::for_vehicle(vehicle);
        Ok(Self {
            // History 1 on the inputs: a subscriber that connects after the first sample (a
            // daemon starting while the autopilot already publishes) still receives it.
            state: pubsub(node, &names.state, STATE_BUFFER, 1)?,
            state_event: event_service(node, &names.state)?,
            nominal: pubsub(node, &names.nominal, COMMAND_BUFFER, 1)?,
            nominal_event: event_service(node, &names.nominal)?,
            filtered: pubsub(node, &names.filtered, COMMAND_BUFFER, 0)?,
            filtered_event: event_service(node, &names.filtered)?,
            diagnostics: pubsub(node, &names.diagnostics, DIAGNOSTICS_BUFFER, 1)?,
            vehicle: vehicle.clone(),
            names,
        })
    }
}
