//! Head-to-head counters: overtakes (a racing car passing another racing
//! car on track, from their centerline progress, checked every 10 ticks)
//! and car-to-car contacts (collision events with another car).

use arena::race::{CarStatus, Obstacle};
use arena::{Event, Race};

pub struct Duel {
    pub overtakes: Vec<u32>,
    pub contacts: Vec<u32>,
    prev: Vec<Option<f64>>,
}

impl Duel {
    pub fn new(n: usize) -> Self {
        Self {
            overtakes: vec![0; n],
            contacts: vec![0; n],
            prev: vec![None; n],
        }
    }

    /// After each step, with that step's events.
    pub fn tick<'a>(&mut self, race: &Race, events: impl IntoIterator<Item = &'a Event>) {
        for ev in events {
            if let Event::Collision {
                car,
                with: Obstacle::Car(_),
                ..
            } = ev
            {
                self.contacts[*car] += 1;
            }
        }
        if !race.ticks().is_multiple_of(10) {
            return;
        }
        let cur: Vec<Option<f64>> = (0..self.prev.len())
            .map(|i| (race.status(i) == CarStatus::Racing).then(|| race.progress(i)))
            .collect();
        self.count_passes(&cur);
        self.prev = cur;
    }

    /// Car i overtakes j when it was behind j and is now ahead, both racing.
    fn count_passes(&mut self, cur: &[Option<f64>]) {
        let n = cur.len();
        for i in 0..n {
            for j in (0..n).filter(|&j| j != i) {
                if let (Some(pi), Some(pj), Some(ci), Some(cj)) =
                    (self.prev[i], self.prev[j], cur[i], cur[j])
                {
                    if pi < pj && ci > cj {
                        self.overtakes[i] += 1;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pass_counts_for_the_passer_only_and_retired_cars_do_not_count() {
        let mut d = Duel::new(3);
        d.prev = vec![Some(1.0), Some(2.0), Some(5.0)];
        d.count_passes(&[Some(3.0), Some(2.5), Some(6.0)]);
        assert_eq!(d.overtakes, vec![1, 0, 0]);
        d.prev = vec![Some(3.0), Some(2.5), Some(6.0)];
        d.count_passes(&[Some(4.0), Some(7.0), None]);
        assert_eq!(
            d.overtakes,
            vec![1, 1, 0],
            "car 2 left: passing it is no overtake"
        );
    }
}
