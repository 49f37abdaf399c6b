//! Who may do what on a league server: Zenoh's own `access_control`,
//! generated from the teams and their roles, for the router that is the
//! only entry point of remote processes.
//!
//! Default deny. Each remote subject is a Zenoh user (`transport/auth/usrpwd`),
//! and every rule names the message kind, the flow and key expressions:
//!
//! | role | sends (ingress) | receives (egress) |
//! |---|---|---|
//! | racer `T` | `put paddock/*/T/drive`; token `paddock/*/T/agent`; queries for `paddock/*/map`, `paddock/league/**` | `paddock/*/T/scan`, `paddock/*/T/odom`, `paddock/*/status`, `paddock/*/events`, `paddock/league/**`; the arena's token |
//! | spectator | queries for `paddock/*/map`, `paddock/league/**` | status, events, poses, every car's odometry, the league; arena and agent tokens |
//! | recorder `T` | `put paddock/samples/T/**` (its stream's host is the team); queries for its acks | its acks, the trainer's status |
//! | follower | queries for `paddock/models/**` | `paddock/models/**` (weights and their updates) |
//! | worker `W` | token `paddock/workers/W/**`; queries `paddock/tournaments/*/claim/W` and `.../report/W`; queryable and replies on `paddock/workers/W/files/**`; everything on `paddock/<race>.W/**` | the tournaments' tokens, the answers to its claims and reports, the coordinator's queries for its files; everything on `paddock/<race>.W/**` |
//! | the server's own processes | everything | everything |
//!
//! Every subject may *declare* subscriptions (and liveliness subscriptions)
//! on `paddock/**` and learn of others' subscriptions and queryables: a
//! declaration says who listens, not what is said. What a subscription
//! receives is filtered per sample on egress, so a subscriber on
//! `paddock/**` receives only what its rules allow. The trainer's, samples'
//! and models' keys are denied outright (deny wins over allow in Zenoh) to
//! a subject without the role, since `paddock/*/status` would match
//! `paddock/trainer/status`.
//!
//! Zenoh cannot change these rules at run time, which is why a remote
//! team's car is named after the team in every race: a team's rules never
//! name a race. A worker's do: a tournament on workers with remote teams
//! knows its races before its router starts, and a race with a remote team
//! that runs on worker `W` has the key name `<race>.W`; `W`'s rules open
//! exactly those keys (`<race>.W` for each such race, no wildcard), as the
//! server's own processes have theirs, so a worker serves the races it is
//! given and cannot read or drive another worker's. The coordinator checks
//! that no two of these names (and no plain race's) are equal.

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::collections::BTreeMap;

/// The Zenoh user of the server's own processes (arena, built-in agents).
pub const SERVER_USER: &str = "paddock-server";

/// What a team may do besides nothing.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::Display,
    strum::VariantNames,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
pub enum Role {
    /// Drives its own car (named after the team) in league races.
    Racer,
    /// Watches: status, events, poses, every car's odometry, the map.
    Spectator,
    /// Records samples for the league's trainer under its own name.
    Recorder,
    /// Fetches the trainer's weights and their updates.
    Follower,
    /// Lends its host to tournaments (`paddock worker`): claims races,
    /// reports them, serves their files; nothing else.
    Worker,
}

/// Keys only a role opens (denied to everyone else, even where a wider
/// allow would match).
const PRIVATE: [(&str, Role); 5] = [
    ("paddock/samples/**", Role::Recorder),
    ("paddock/trainer/**", Role::Recorder),
    ("paddock/models/**", Role::Follower),
    ("paddock/workers/**", Role::Worker),
    ("paddock/tournaments/**", Role::Worker),
];

const ALL: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

/// One rule: `permission` for `messages` on `keys` in `flows`.
fn rule(id: String, permission: &str, flows: &[&str], messages: &[&str], keys: &[String]) -> Value {
    json!({
        "id": id,
        "permission": permission,
        "flows": flows,
        "messages": messages,
        "key_exprs": keys,
    })
}

fn keys(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

/// The key name of race `race` (its plain key name) run on worker
/// `worker` for a tournament with remote teams.
pub fn worker_race_key(race: &str, worker: &str) -> String {
    format!("{race}.{worker}")
}

/// The rules of one team (ids prefixed with the team); `worker_races`: the
/// plain key names of the races a worker may run for remote teams.
fn team_rules(team: &str, roles: &[Role], worker_races: &[String]) -> Vec<Value> {
    let t = team;
    let id = |what: &str| format!("{t}-{what}");
    const IN: &[&str] = &["ingress"];
    const OUT: &[&str] = &["egress"];
    let mut r = vec![
        rule(
            id("listen"),
            "allow",
            IN,
            &[
                "declare_subscriber",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            &keys(&["paddock/**"]),
        ),
        rule(
            id("declarations"),
            "allow",
            OUT,
            &["declare_subscriber", "declare_queryable"],
            &keys(&["paddock/**"]),
        ),
        rule(
            id("ask"),
            "allow",
            IN,
            &["query"],
            &keys(&["paddock/*/map", "paddock/league/**"]),
        ),
        rule(
            id("answers"),
            "allow",
            OUT,
            &["reply"],
            &keys(&["paddock/*/map", "paddock/league/**"]),
        ),
        rule(
            id("public"),
            "allow",
            OUT,
            &["put"],
            &keys(&["paddock/*/status", "paddock/*/events", "paddock/league/**"]),
        ),
        rule(
            id("arena-token"),
            "allow",
            OUT,
            &["liveliness_token"],
            &keys(&["paddock/*/arena"]),
        ),
    ];
    for role in roles {
        match role {
            Role::Racer => {
                r.push(rule(
                    id("drive"),
                    "allow",
                    IN,
                    &["put"],
                    &[format!("paddock/*/{t}/drive")],
                ));
                r.push(rule(
                    id("agent-token"),
                    "allow",
                    IN,
                    &["liveliness_token"],
                    &[format!("paddock/*/{t}/agent")],
                ));
                r.push(rule(
                    id("sensors"),
                    "allow",
                    OUT,
                    &["put"],
                    &[format!("paddock/*/{t}/scan"), format!("paddock/*/{t}/odom")],
                ));
            }
            Role::Spectator => {
                r.push(rule(
                    id("watch"),
                    "allow",
                    OUT,
                    &["put"],
                    &keys(&["paddock/*/poses", "paddock/*/*/odom"]),
                ));
                r.push(rule(
                    id("watch-tokens"),
                    "allow",
                    OUT,
                    &["liveliness_token"],
                    &keys(&["paddock/*/*/agent"]),
                ));
            }
            Role::Recorder => {
                r.push(rule(
                    id("record"),
                    "allow",
                    IN,
                    &["put"],
                    &[format!("paddock/samples/{t}/**")],
                ));
                r.push(rule(
                    id("acks-ask"),
                    "allow",
                    IN,
                    &["query"],
                    &[format!("paddock/trainer/acks/{t}/**")],
                ));
                r.push(rule(
                    id("acks"),
                    "allow",
                    OUT,
                    &["reply"],
                    &[format!("paddock/trainer/acks/{t}/**")],
                ));
                r.push(rule(
                    id("trainer-status"),
                    "allow",
                    OUT,
                    &["put"],
                    &keys(&["paddock/trainer/status"]),
                ));
            }
            Role::Worker => {
                r.push(rule(
                    id("worker-token"),
                    "allow",
                    IN,
                    &["liveliness_token"],
                    &[format!("paddock/workers/{t}/**")],
                ));
                r.push(rule(
                    id("tournaments"),
                    "allow",
                    OUT,
                    &["liveliness_token"],
                    &keys(&["paddock/tournaments/*"]),
                ));
                let asks = [
                    format!("paddock/tournaments/*/claim/{t}"),
                    format!("paddock/tournaments/*/report/{t}"),
                ];
                r.push(rule(id("work-ask"), "allow", IN, &["query"], &asks));
                r.push(rule(id("work-answers"), "allow", OUT, &["reply"], &asks));
                let files = [format!("paddock/workers/{t}/files/**")];
                r.push(rule(
                    id("files-serve"),
                    "allow",
                    IN,
                    &["declare_queryable", "reply"],
                    &files,
                ));
                r.push(rule(id("files-asked"), "allow", OUT, &["query"], &files));
                if !worker_races.is_empty() {
                    let races: Vec<String> = worker_races
                        .iter()
                        .map(|k| format!("paddock/{}/**", worker_race_key(k, t)))
                        .collect();
                    r.push(rule(
                        id("races"),
                        "allow",
                        &["ingress", "egress"],
                        &ALL,
                        &races,
                    ));
                }
            }
            Role::Follower => {
                r.push(rule(
                    id("models-ask"),
                    "allow",
                    IN,
                    &["query", "declare_subscriber"],
                    &keys(&["paddock/models/**"]),
                ));
                r.push(rule(
                    id("models"),
                    "allow",
                    OUT,
                    &["reply", "put"],
                    &keys(&["paddock/models/**"]),
                ));
            }
        }
    }
    let private: Vec<String> = PRIVATE
        .iter()
        .filter(|(_, role)| !roles.contains(role))
        .map(|(k, _)| k.to_string())
        .collect();
    if !private.is_empty() {
        r.push(rule(
            id("private"),
            "deny",
            &["ingress", "egress"],
            &ALL,
            &private,
        ));
    }
    r
}

/// Zenoh's `access_control` section for these teams (name → roles), and
/// the races workers may run for remote teams (their plain key names).
pub fn access_control(teams: &BTreeMap<String, Vec<Role>>, worker_races: &[String]) -> Value {
    let mut rules = vec![rule(
        "server-all".into(),
        "allow",
        &["ingress", "egress"],
        &ALL,
        &keys(&["**"]),
    )];
    let mut subjects = vec![json!({"id": "server", "usernames": [SERVER_USER]})];
    let mut policies =
        vec![json!({"id": "server", "rules": ["server-all"], "subjects": ["server"]})];
    for (team, roles) in teams {
        let tr = team_rules(team, roles, worker_races);
        let ids: Vec<Value> = tr.iter().map(|r| r["id"].clone()).collect();
        rules.extend(tr);
        subjects.push(json!({"id": format!("team-{team}"), "usernames": [team]}));
        policies.push(json!({
            "id": format!("team-{team}"),
            "rules": ids,
            "subjects": [format!("team-{team}")],
        }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_racer_may_drive_only_its_own_car_and_private_keys_are_denied() {
        let mut teams = BTreeMap::new();
        teams.insert("red".to_string(), vec![Role::Racer]);
        teams.insert("obs".to_string(), vec![Role::Spectator, Role::Follower]);
        let acl = access_control(&teams, &[]);
        let rules = acl["rules"].as_array().unwrap();
        let find = |id: &str| rules.iter().find(|r| r["id"] == id).cloned();
        let drive = find("red-drive").unwrap();
        assert_eq!(drive["key_exprs"], json!(["paddock/*/red/drive"]));
        assert_eq!(drive["flows"], json!(["ingress"]));
        assert!(find("obs-drive").is_none());
        let private = find("red-private").unwrap();
        assert_eq!(private["permission"], "deny");
        assert!(private["key_exprs"]
            .as_array()
            .unwrap()
            .contains(&json!("paddock/models/**")));
        let obs_private = find("obs-private").unwrap();
        assert!(!obs_private["key_exprs"]
            .as_array()
            .unwrap()
            .contains(&json!("paddock/models/**")));
        // A worker's rules name it; nobody else may touch the work keys.
        teams.insert("lab".to_string(), vec![Role::Worker]);
        let acl = access_control(&teams, &["t-tt1".to_string(), "t-h2h".to_string()]);
        let rules = acl["rules"].as_array().unwrap();
        let find = |id: &str| rules.iter().find(|r| r["id"] == id).cloned();
        assert_eq!(
            find("lab-work-ask").unwrap()["key_exprs"],
            json!([
                "paddock/tournaments/*/claim/lab",
                "paddock/tournaments/*/report/lab"
            ])
        );
        assert!(find("lab-private").is_some_and(|p| !p["key_exprs"]
            .as_array()
            .unwrap()
            .contains(&json!("paddock/workers/**"))));
        // Its races for remote teams, by name, and nobody else's.
        assert_eq!(
            find("lab-races").unwrap()["key_exprs"],
            json!(["paddock/t-tt1.lab/**", "paddock/t-h2h.lab/**"])
        );
        assert!(find("red-races").is_none() && find("obs-races").is_none());
        assert!(find("red-private").is_some_and(|p| p["key_exprs"]
            .as_array()
            .unwrap()
            .contains(&json!("paddock/tournaments/**"))));
        // Unique ids, every policy's rules exist.
        let ids: std::collections::HashSet<_> =
            rules.iter().map(|r| r["id"].as_str().unwrap()).collect();
        assert_eq!(ids.len(), rules.len());
        for p in acl["policies"].as_array().unwrap() {
            for r in p["rules"].as_array().unwrap() {
                assert!(ids.contains(r.as_str().unwrap()), "{r}");
            }
        }
    }
}
