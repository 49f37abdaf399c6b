//! Key expressions.
//!
//! | key | publisher | payload |
//! |---|---|---|
//! | `paddock/<race>/<car>/scan` | arena | `sensor_msgs/msg/LaserScan`, CDR |
//! | `paddock/<race>/<car>/odom` | arena | `nav_msgs/msg/Odometry`, CDR |
//! | `paddock/<race>/<car>/drive` | agent | `ackermann_msgs/msg/AckermannDriveStamped`, CDR |
//! | `paddock/<race>/<car>/agent` | agent | liveliness token while the agent runs |
//! | `paddock/<race>/status` | arena | JSON, 10 Hz |
//! | `paddock/<race>/events` | arena | JSON, one sample an event |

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
pub fn status(race: &str) -> String {
    format!("{ROOT}/{race}/status")
}
pub fn events(race: &str) -> String {
    format!("{ROOT}/{race}/events")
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
