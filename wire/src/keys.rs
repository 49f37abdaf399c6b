//! Key expressions.
//!
//! | key | publisher | payload |
//! |---|---|---|
//! | `paddock/<race>/<car>/scan` | arena | `sensor_msgs/msg/LaserScan`, CDR |
//! | `paddock/<race>/<car>/odom` | arena | `nav_msgs/msg/Odometry`, CDR |
//! | `paddock/<race>/<car>/drive` | agent | `ackermann_msgs/msg/AckermannDriveStamped`, CDR |
//! | `paddock/<race>/<car>/agent` | agent | liveliness token while the agent runs |
//! | `paddock/<race>/arena` | arena | liveliness token while the arena runs |
//! | `paddock/<race>/map` | arena (queryable) | the track's map, a PNG in parts (see `json::MapPart`) |
//! | `paddock/<race>/poses` | arena | JSON, 30 Hz: every car's pose and command |
//! | `paddock/<race>/status` | arena | JSON, 10 Hz |
//! | `paddock/<race>/events` | arena | JSON, one sample an event |
//! | `paddock/samples/<host>/<race>/<car>` | recording agent | `paddock_msgs/msg/SampleBatch`, CDR |
//! | `paddock/trainer/acks/<host>/<race>/<car>` | trainer (queryable) | JSON: the sequence ranges it holds |
//! | `paddock/trainer/status` | trainer | JSON, 1 Hz |
//! | `paddock/models/<name>` | trainer (queryable) | the latest safetensors; attachment JSON step and metrics |
//! | `paddock/models/<name>/updated` | trainer | JSON, one sample a checkpoint |
//! | `paddock/league/next` | league server | JSON `LeagueAnnouncement`, 2 Hz: the race about to start or running, or the league's end |

pub const ROOT: &str = "paddock";

pub fn scan(race: &str, car: &str) -> String {
    format!("{ROOT}/{race}/{car}/scan")
}
pub fn odom(race: &str, car: &str) -> String {
    format!("{ROOT}/{race}/{car}/odom")
}
pub fn drive(race: &str, car: &str) -> String {
    format!("{ROOT}/{race}/{car}/drive")
}
/// A car's three per-tick keys: scan, odometry, drive.
pub fn car_streams(race: &str, car: &str) -> [String; 3] {
    [scan(race, car), odom(race, car), drive(race, car)]
}
/// Every car's drive key of a race.
pub fn drives(race: &str) -> String {
    format!("{ROOT}/{race}/*/drive")
}
pub fn agent_token(race: &str, car: &str) -> String {
    format!("{ROOT}/{race}/{car}/agent")
}
pub fn agent_tokens(race: &str) -> String {
    format!("{ROOT}/{race}/*/agent")
}
/// The arena's liveliness token: agents leave when it goes.
pub fn arena_token(race: &str) -> String {
    format!("{ROOT}/{race}/arena")
}
/// The arena's map queryable.
pub fn map(race: &str) -> String {
    format!("{ROOT}/{race}/map")
}
/// Every car's pose, 30 Hz of wall time.
pub fn poses(race: &str) -> String {
    format!("{ROOT}/{race}/poses")
}
pub fn status(race: &str) -> String {
    format!("{ROOT}/{race}/status")
}
pub fn events(race: &str) -> String {
    format!("{ROOT}/{race}/events")
}

pub fn samples(host: &str, race: &str, car: &str) -> String {
    format!("{ROOT}/samples/{host}/{race}/{car}")
}
/// Every stream's samples.
pub const SAMPLES_ALL: &str = "paddock/samples/**";
/// The stream name `<host>/<race>/<car>` of a samples key.
pub fn stream_of_samples(key: &str) -> Option<&str> {
    key.strip_prefix("paddock/samples/")
}
/// The samples key of a stream `<host>/<race>/<car>` (None if it is not one).
pub fn samples_of_stream(stream: &str) -> Option<String> {
    let p: Vec<&str> = stream.split('/').collect();
    (p.len() == 3 && p.iter().all(|c| valid_name(c))).then(|| samples(p[0], p[1], p[2]))
}
pub fn acks(stream: &str) -> String {
    format!("{ROOT}/trainer/acks/{stream}")
}
pub const ACKS_ALL: &str = "paddock/trainer/acks/**";
pub const TRAINER_STATUS: &str = "paddock/trainer/status";
/// A league server's announcements (`json::LeagueAnnouncement`).
pub const LEAGUE_NEXT: &str = "paddock/league/next";
pub fn model(name: &str) -> String {
    format!("{ROOT}/models/{name}")
}
pub fn model_updated(name: &str) -> String {
    format!("{ROOT}/models/{name}/updated")
}

/// The car of a key `paddock/<race>/<car>/<leaf>`.
pub fn car_of(key: &str) -> Option<&str> {
    let mut parts = key.split('/');
    match (
        parts.next(),
        parts.next(),
        parts.next(),
        parts.next(),
        parts.next(),
    ) {
        (Some(ROOT), Some(_), Some(car), Some(_), None) => Some(car),
        _ => None,
    }
}

/// Whether a name can be one chunk of a key expression.
pub fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.')
}

/// MCAP topic names of race logs, `paddock collect` output and the
/// trainer's dataset (the ROS 2 names a bag of one car would have, under
/// the car's name).
pub mod topic {
    pub const MAP: &str = "/map";
    pub const STATUS: &str = "/status";
    pub const EVENTS: &str = "/events";
    /// `tf2_msgs/msg/TFMessage`: `map` → `<car>` → `<car>/laser`.
    pub const TF: &str = "/tf";
    /// `visualization_msgs/msg/MarkerArray`: each car's outline and name.
    pub const FOOTPRINTS: &str = "/footprints";

    /// What a per-car topic carries.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum Leaf {
        Scan,
        Odom,
        Drive,
    }

    impl Leaf {
        pub fn name(self) -> &'static str {
            match self {
                Self::Scan => "scan",
                Self::Odom => "odom",
                Self::Drive => "drive",
            }
        }
    }

    /// `/<car>/<leaf>`.
    pub fn car(car: &str, leaf: Leaf) -> String {
        format!("/{car}/{}", leaf.name())
    }
    pub fn scan(car_name: &str) -> String {
        car(car_name, Leaf::Scan)
    }
    pub fn odom(car_name: &str) -> String {
        car(car_name, Leaf::Odom)
    }
    pub fn drive(car_name: &str) -> String {
        car(car_name, Leaf::Drive)
    }

    /// The car and leaf of `/<car>/<leaf>` (None for any other topic).
    pub fn parse(topic: &str) -> Option<(&str, Leaf)> {
        let (car, leaf) = topic.strip_prefix('/')?.split_once('/')?;
        let leaf = match leaf {
            "scan" => Leaf::Scan,
            "odom" => Leaf::Odom,
            "drive" => Leaf::Drive,
            _ => return None,
        };
        (!car.is_empty() && !car.contains('/')).then_some((car, leaf))
    }

    /// `/samples/<host>/<race>/<car>`: a stream's batches in a trainer dataset.
    pub fn samples(stream: &str) -> String {
        format!("/samples/{stream}")
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn car_topics_round_trip_and_others_are_not_car_topics() {
            assert_eq!(odom("car1"), "/car1/odom");
            assert_eq!(parse(&scan("red")), Some(("red", Leaf::Scan)));
            assert_eq!(parse("/a/b/scan"), None);
            assert_eq!(parse("/events"), None);
            assert_eq!(parse("//scan"), None);
            assert_eq!(parse("/car1/lidar"), None);
        }
    }
}
