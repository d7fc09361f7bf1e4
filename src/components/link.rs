use bevy_ecs::prelude::Component;
use serde::{Deserialize, Serialize};

/// How one device link is doing, as the platform reports it. The platform only reports: the
/// core decides what a loss means (`odometry` takes a new encoder reference when the
/// generation changes, the follower holds the motors at zero while the MBot link is lost, the
/// mission fails when a link stopped).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LinkState {
    /// The port is open.
    Connected,
    /// The port was lost at `since_s` (schedule clock); the link is reopening it.
    Lost {
        /// When the loss was first seen, s.
        since_s: f64,
    },
    /// The link ended for good (its thread stopped): why.
    Stopped(String),
}

/// One device's link: its state and which connection its data come from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DeviceLink {
    /// Open, lost or stopped.
    pub state: LinkState,
    /// The connection the device's data come from: 0 for the first, one more after every
    /// loss. Readings of two generations need not continue each other (a reconnected board
    /// may have restarted its counters).
    pub generation: u64,
}

impl DeviceLink {
    /// A link on its first connection.
    pub fn connected() -> Self {
        Self {
            state: LinkState::Connected,
            generation: 0,
        }
    }

    /// Lost now (and not stopped).
    pub fn is_lost(&self) -> bool {
        matches!(self.state, LinkState::Lost { .. })
    }

    /// Why the link stopped, if it did.
    pub fn stopped(&self) -> Option<&str> {
        match &self.state {
            LinkState::Stopped(reason) => Some(reason),
            _ => None,
        }
    }
}

/// The health of the robot's device links, published by the platform in Sense. `None` for a
/// device means no link to watch: the simulator has none (its devices cannot be lost, so it
/// leaves the component at its default), the hardware plugin fills the devices it opened.
#[derive(Component, Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LinkHealth {
    /// The MBot control board (encoders, gyro, motors).
    pub mbot: Option<DeviceLink>,
    /// The lidar.
    pub lidar: Option<DeviceLink>,
    /// The forklift servo.
    pub forklift: Option<DeviceLink>,
}

impl LinkHealth {
    /// The MBot link's generation (0 without a link).
    pub fn mbot_generation(&self) -> u64 {
        self.mbot.as_ref().map_or(0, |l| l.generation)
    }

    /// The motors cannot be trusted to do what is asked: the MBot link is lost.
    pub fn motors_unreachable(&self) -> bool {
        self.mbot.as_ref().is_some_and(DeviceLink::is_lost)
    }

    /// The device links, named.
    fn named(&self) -> [(&'static str, Option<&DeviceLink>); 3] {
        [
            ("MBot", self.mbot.as_ref()),
            ("lidar", self.lidar.as_ref()),
            ("forklift", self.forklift.as_ref()),
        ]
    }

    /// The first stopped link, as "device: reason".
    pub fn stopped(&self) -> Option<String> {
        self.named().into_iter().find_map(|(name, link)| {
            let reason = link?.stopped()?;
            Some(format!("the {name} link stopped: {reason}"))
        })
    }

    /// The first link lost for longer than `timeout_s` at `now_s`, said as why the mission
    /// cannot go on.
    pub fn lost_longer_than(&self, now_s: f64, timeout_s: f64) -> Option<String> {
        self.named()
            .into_iter()
            .find_map(|(name, link)| match link?.state {
                LinkState::Lost { since_s } if now_s - since_s > timeout_s => Some(format!(
                    "the {name} link was lost at {since_s:.1} s and is not back after {:.1} s \
                 (link_loss_timeout_s {timeout_s} in control.ron)",
                    now_s - since_s
                )),
                _ => None,
            })
    }
}
