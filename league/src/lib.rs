//! Who may join a Paddock league and where its races run: the domain of
//! `paddock teams`, `paddock serve` and `paddock worker`, built on the
//! `tournament` crate (schedules, the runner, metrics, reports), which knows
//! nothing of it.
//!
//! - [`teams`]: a league's teams, their credentials and client configs;
//! - [`access`]: the league router's access rules for the teams' roles;
//! - [`serve`]: `paddock serve`: the router, announcements, the races;
//! - [`work`]: the keys and messages between a coordinator and its workers;
//! - [`transfer`]: a race's files back over Zenoh, in checked chunks;
//! - [`worker`]: `paddock worker`: a host lending its cores to tournaments;
//! - [`coordinator`]: a tournament's races spread over the workers present.

pub mod access;
pub mod coordinator;
pub mod serve;
pub mod teams;
pub mod transfer;
pub mod work;
pub mod worker;
