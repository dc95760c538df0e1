//! iceoryx2 service names derived from a vehicle id: `leash/<vehicle>/<topic>`.

use std::fmt;

/// Longest vehicle id accepted, in bytes.
pub const MAX_VEHICLE_ID_LEN: usize = 48;

/// Why a vehicle id was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum VehicleIdError {
    /// The id is empty.
    #[error("vehicle id is empty")]
    Empty,
    /// The id is longer than [`MAX_VEHICLE_ID_LEN`].
    #[error("vehicle id {id:?} is {len} bytes long, at most {MAX_VEHICLE_ID_LEN} are allowed")]
    TooLong {
        /// The refused id.
        id: String,
        /// Its length in bytes.
        len: usize,
    },
    /// The id holds a character outside `[A-Za-z0-9_-]`.
    #[error("vehicle id {id:?} holds {bad:?}; only ASCII letters, digits, '-' and '_' are allowed")]
    BadCharacter {
        /// The refused id.
        id: String,
        /// The first offending character.
        bad: char,
    },
}

/// A validated vehicle id.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct VehicleId(String);

impl VehicleId {
    /// Validates `id`: 1 to 48 characters from `[A-Za-z0-9_-]`.
    pub fn new(id: &str) -> Result<Self, VehicleIdError> {
        if id.is_empty() {
            return Err(VehicleIdError::Empty);
        }
        if id.len() > MAX_VEHICLE_ID_LEN {
            return Err(VehicleIdError::TooLong {
                id: id.to_owned(),
                len: id.len(),
            });
        }
        if let Some(bad) = id
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || *c == '-' || *c == '_'))
        {
            return Err(VehicleIdError::BadCharacter {
                id: id.to_owned(),
                bad,
            });
        }
        Ok(Self(id.to_owned()))
    }

    /// The id as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for VehicleId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// The four topics of one vehicle, each a publish-subscribe service paired with an event service
/// of the same name plus `/event`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// `leash/<vehicle>/state`: [`crate::VehicleState`], autopilot → daemon.
    pub state: String,
    /// `leash/<vehicle>/nominal`: [`crate::NominalCommand`], autopilot → daemon.
    pub nominal: String,
    /// `leash/<vehicle>/filtered`: [`crate::FilteredCommand`], daemon → autopilot.
    pub filtered: String,
    /// `leash/<vehicle>/diagnostics`: [`crate::Diagnostics`], daemon → tools.
    pub diagnostics: String,
}

impl ServiceNames {
    /// Names for `vehicle`.
    pub fn for_vehicle(vehicle: &VehicleId) -> Self {
        let topic = |t: &str| format!("leash/{}/{t}", vehicle.as_str());
        Self {
            state: topic("state"),
            nominal: topic("nominal"),
            filtered: topic("filtered"),
            diagnostics: topic("diagnostics"),
        }
    }

    /// The event service paired with a publish-subscribe service name.
    pub fn event_of(pubsub: &str) -> String {
        format!("{pubsub}/event")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_vehicle() {
        let names = ServiceNames::for_vehicle(&VehicleId::new("uav-1").unwrap());
        assert_eq!(names.state, "leash/uav-1/state");
        assert_eq!(names.nominal, "leash/uav-1/nominal");
        assert_eq!(names.filtered, "leash/uav-1/filtered");
        assert_eq!(names.diagnostics, "leash/uav-1/diagnostics");
        assert_eq!(
            ServiceNames::event_of(&names.state),
            "leash/uav-1/state/event"
        );
    }

    #[test]
    fn bad_ids_are_refused() {
        assert_eq!(VehicleId::new(""), Err(VehicleIdError::Empty));
        assert!(matches!(
            VehicleId::new("a/b"),
            Err(VehicleIdError::BadCharacter { bad: '/', .. })
        ));
        assert!(matches!(
            VehicleId::new("ü"),
            Err(VehicleIdError::BadCharacter { .. })
        ));
        assert!(matches!(
            VehicleId::new(&"x".repeat(49)),
            Err(VehicleIdError::TooLong { len: 49, .. })
        ));
        assert!(VehicleId::new(&"x".repeat(48)).is_ok());
    }
}
