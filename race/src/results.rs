//! A race's `results.json` and its status samples, from the simulator and
//! the arena's own counters.

use crate::duel::Duel;
use arena::Race;
use wire::json::{CarResult, CarStatus, RaceStatus};

/// Each car's result: `agents[i]` drove car i, `links[i]` is what the arena
/// counted of its commands.
pub fn car_results(
    race: &Race,
    agents: &[&str],
    links: &[crate::link::CarLink],
    duel: &Duel,
) -> Vec<CarResult> {
    race.results()
        .into_iter()
        .enumerate()
        .map(|(i, r)| CarResult {
            car: r.car,
            agent: agents[i].to_string(),
            finished: r.finished,
            retired: r.retired,
            position: r.position,
            laps_completed: r.laps,
            lap_times: r.lap_times,
            total_time: r.total_time,
            collisions: r.collisions,
            mean_abs_steer_rate: r.mean_abs_steer_rate,
            abs_mean_steer_rate: r.abs_mean_steer_rate,
            missed_deadlines: links[i].missed,
            rejected_commands: r.rejected_commands,
            scans: links[i].scans,
            commands: links[i].commands,
            command_age_ms: wire::json::Spread::of_counts(&links[i].ages_ns, 1e-6),
            progress_m: r.progress,
            overtakes: duel.overtakes[i],
            car_contacts: duel.contacts[i],
            retire_reason: r.retire_reason,
            wrong_way_m: r.wrong_way_m,
            longest_stay: Some(wire::json::StayJson {
                seconds: r.longest_stay.seconds,
                x: r.longest_stay.x,
                y: r.longest_stay.y,
                from_s: r.longest_stay.from,
            }),
            agent_stats: None,
        })
        .collect()
}

/// The status sample: every car's laps, position and counters.
pub fn status(race: &Race, missed: &[u64], wall_seconds: f64) -> RaceStatus {
    RaceStatus {
        time: race.time(),
        tick: race.ticks(),
        real_time_factor: if wall_seconds > 0.0 {
            race.time() / wall_seconds
        } else {
            0.0
        },
        cars: race
            .results()
            .into_iter()
            .zip(missed)
            .enumerate()
            .map(|(i, (r, &m))| CarStatus {
                command: {
                    let c = race.command(i);
                    wire::Drive {
                        steer: c.steer,
                        speed: c.speed,
                    }
                },
                car: r.car,
                laps: r.laps,
                lap_times: r.lap_times,
                collisions: r.collisions,
                position: r.position,
                progress: r.progress,
                finished: r.finished,
                retired: r.retired,
                missed_deadlines: m,
                rejected_commands: r.rejected_commands,
            })
            .collect(),
    }
}

/// Every racing car's pose and command (`paddock/<race>/poses`).
pub fn poses(race: &Race, names: &[String]) -> wire::json::Poses {
    wire::json::Poses {
        time: race.time(),
        cars: names
            .iter()
            .enumerate()
            .filter(|&(i, _)| race.status(i) == arena::race::CarStatus::Racing)
            .map(|(i, n)| {
                let (o, c) = (race.odometry(i), race.command(i));
                let pose = wire::json::CarPose {
                    x: o.x,
                    y: o.y,
                    yaw: o.yaw,
                    v: o.v,
                    steer: c.steer,
                    speed: c.speed,
                };
                (n.clone(), pose)
            })
            .collect(),
    }
}

/// The results table `paddock race` prints.
pub fn print_table(r: &wire::json::RaceResults) {
    println!(
        "{} laps of {} ({}), {:.2} s of sim time",
        r.laps, r.track, r.mode, r.sim_time
    );
    println!(
        "{:<4} {:<10} {:<9} {:>5} {:>10} {:>9} {:>10} {:>8} {:>8}",
        "pos", "car", "agent", "laps", "total s", "best lap", "collisions", "missed", "rejected"
    );
    let mut cars: Vec<&CarResult> = r.cars.iter().collect();
    cars.sort_by_key(|c| c.position);
    for c in cars {
        let best = c.lap_times.iter().copied().reduce(f64::min);
        let state = if c.finished {
            ""
        } else if c.retired {
            " (retired)"
        } else {
            " (running)"
        };
        println!(
            "{:<4} {:<10} {:<9} {:>5} {:>10.2} {:>9} {:>10} {:>8} {:>8}{state}",
            c.position,
            c.car,
            c.agent,
            c.laps_completed,
            c.total_time,
            best.map(|b| format!("{b:.2}"))
                .unwrap_or_else(|| "-".into()),
            c.collisions,
            c.missed_deadlines,
            c.rejected_commands,
        );
    }
}
