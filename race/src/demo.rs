//! `paddock sim race`: an in-process race of scripted centerline followers
//! (no Zenoh, no agents), with the same `results.json` as `paddock race`.

use crate::duel::Duel;
use anyhow::Result;
use arena::pursuit::PurePursuit;
use arena::{CarSpec, Command, Race, RaceSettings, VehicleParams};
use std::sync::Arc;
use wire::json::RaceResults;

/// Each scripted driver's command for its car's current state.
pub fn scripted_commands(race: &Race, drivers: &[PurePursuit], cmds: &mut [Command]) {
    let cl = &race.track().centerline;
    let params = VehicleParams::default();
    for (i, cmd) in cmds.iter_mut().enumerate() {
        let st = race.state(i);
        let s = cl.project_near(st.x, st.y, race.segment(i), 8, 3.0).s;
        *cmd = drivers[i].command(cl, &params, &st, s);
    }
}

/// Scripted drivers of the demo: different lines and speeds so they race.
pub fn demo_driver(i: usize) -> PurePursuit {
    PurePursuit {
        max_speed: 5.0 + 0.5 * (i % 3) as f64,
        offset: [0.0, 0.35, -0.35][i % 3],
        ..PurePursuit::default()
    }
}

/// The race and its results; `on_lap(car, lap, lap_time, time)` is told
/// each lap as it is driven.
pub fn demo_race(
    track: &str,
    cars: usize,
    laps: u32,
    seed: u64,
    mut on_lap: impl FnMut(&str, u32, f64, f64),
) -> Result<(Race, RaceResults)> {
    let f = bounds::Fields::new("");
    f.int("cars", cars, 1, crate::config::MAX_CARS)?;
    f.int("laps", laps, 1, 10_000)?;
    let track = Arc::new(arena::resolve_track(track)?);
    let settings = RaceSettings {
        laps,
        seed,
        ..RaceSettings::default()
    };
    let specs = (0..cars)
        .map(|i| CarSpec::new(format!("car{}", i + 1)))
        .collect();
    let mut race = Race::new(track.clone(), settings, specs)?;
    let drivers: Vec<PurePursuit> = (0..cars).map(demo_driver).collect();
    let mut cmds = vec![Command::default(); cars];
    let mut duel = Duel::new(cars);
    while !race.is_over() {
        scripted_commands(&race, &drivers, &mut cmds);
        let events = race.step(&cmds);
        duel.tick(&race, &events);
        for ev in &events {
            if let arena::Event::Lap {
                car,
                lap,
                lap_time,
                time,
            } = ev
            {
                on_lap(race.car_name(*car), *lap, *lap_time, *time);
            }
        }
    }
    let agents = vec!["pursuit"; cars];
    let results = RaceResults {
        race: "sim".into(),
        track: track.name.clone(),
        laps,
        mode: "in-process".into(),
        sim_time: race.time(),
        cars: crate::results::car_results(
            &race,
            &agents,
            &vec![crate::link::CarLink::default(); cars],
            &duel,
        ),
        timing: None,
    };
    Ok((race, results))
}
