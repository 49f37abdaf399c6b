//! The summary statistics Paddock reports (compute times, round trips, lap
//! times), computed one way everywhere.

/// The `q`-quantile (0..=1) of `values` by the nearest rank on the sorted
/// values, `(n - 1) * q` rounded; NaN for no values. Sorts `values`.
pub fn percentile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    values[((values.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize]
}

/// The arithmetic mean; NaN for no values.
pub fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        f64::NAN
    } else {
        values.iter().sum::<f64>() / values.len() as f64
    }
}

/// The sample standard deviation (n - 1); 0 for fewer than two values.
pub fn std_dev(values: &[f64]) -> f64 {
    if values.len() < 2 {
        return 0.0;
    }
    let m = mean(values);
    (values.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (values.len() - 1) as f64).sqrt()
}

/// A count of each value of a set of integers (command ages in ns: a few
/// distinct values a race, one a tick): the same nearest-rank percentiles
/// as [`percentile`] over the values, in memory for the distinct ones.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counts {
    counts: std::collections::BTreeMap<u64, u64>,
    len: u64,
}

impl Counts {
    pub fn add(&mut self, v: u64) {
        *self.counts.entry(v).or_default() += 1;
        self.len += 1;
    }

    /// Takes one `v` back out; false if there was none.
    pub fn remove(&mut self, v: u64) -> bool {
        let Some(n) = self.counts.get_mut(&v) else {
            return false;
        };
        *n -= 1;
        if *n == 0 {
            self.counts.remove(&v);
        }
        self.len -= 1;
        true
    }

    pub fn len(&self) -> u64 {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The value at rank `(len - 1) * q` rounded of the sorted values.
    pub fn percentile(&self, q: f64) -> Option<u64> {
        let rank = ((self.len.checked_sub(1)?) as f64 * q.clamp(0.0, 1.0)).round() as u64;
        let mut seen = 0;
        self.counts.iter().find_map(|(&v, &n)| {
            seen += n;
            (seen > rank).then_some(v)
        })
    }

    pub fn max(&self) -> Option<u64> {
        self.counts.keys().next_back().copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_give_the_percentiles_of_the_values_they_count() {
        // Ages of a real-time race: many at one or two ticks, a tail.
        let values: Vec<u64> = (0..1000u64)
            .map(|i| 10_000_000 * (1 + (i * 7919 % 13 == 0) as u64 + (i % 97 == 0) as u64 * 5))
            .collect();
        let mut c = Counts::default();
        for &v in &values {
            c.add(v);
        }
        let mut f: Vec<f64> = values.iter().map(|&v| v as f64).collect();
        for q in [0.0, 0.25, 0.5, 0.9, 0.99, 1.0] {
            assert_eq!(
                c.percentile(q).unwrap() as f64,
                percentile(&mut f, q),
                "q {q}"
            );
        }
        assert_eq!(c.max(), values.iter().max().copied());
        assert_eq!(c.len(), 1000);
        // Taking one back out is as if it had not been counted.
        assert!(c.remove(60_000_000) && !c.remove(1));
        let mut fewer = values.clone();
        let at = fewer.iter().position(|&v| v == 60_000_000).unwrap();
        fewer.remove(at);
        let mut f: Vec<f64> = fewer.iter().map(|&v| v as f64).collect();
        assert_eq!(c.percentile(0.99).unwrap() as f64, percentile(&mut f, 0.99));
        assert_eq!(Counts::default().percentile(0.5), None);
    }

    #[test]
    fn nearest_rank_percentiles_mean_and_spread() {
        let mut v = vec![5.0, 1.0, 4.0, 2.0, 3.0];
        assert_eq!(percentile(&mut v, 0.5), 3.0);
        assert_eq!(percentile(&mut v, 0.99), 5.0);
        assert_eq!(percentile(&mut v, 0.0), 1.0);
        assert!(percentile(&mut [], 0.5).is_nan());
        assert_eq!(mean(&[1.0, 2.0, 6.0]), 3.0);
        assert!(mean(&[]).is_nan());
        assert!((std_dev(&[1.0, 2.0, 3.0]) - 1.0).abs() < 1e-12);
        assert_eq!(std_dev(&[4.0]), 0.0);
    }
}
