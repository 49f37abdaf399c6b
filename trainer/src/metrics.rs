//! A batch's [`Metrics`], and `metrics.csv`: one row per training step (and
//! per held-out evaluation), written by `paddock train` and `paddock
//! trainer` alike and read by the tournament report, by column name.
//!
//! Offline runs write `step,split,loss,mae,nll` (`split`: `train` or
//! `val`); the online trainer adds `replay_rows` (its replay buffer) and
//! `new_samples` (samples received so far): [`Layout`].

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::path::Path;

/// Metrics of one batch or split: the loss trained on, the steering's mean
/// absolute error, the negative log-likelihood.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct Metrics {
    pub loss: f64,
    pub mae: f64,
    pub nll: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricsRow {
    pub step: u64,
    pub split: Split,
    pub loss: f64,
    pub mae: f64,
    pub nll: f64,
    #[serde(default)]
    pub replay_rows: Option<usize>,
    #[serde(default)]
    pub new_samples: Option<u64>,
}

/// The columns a writer writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// `step,split,loss,mae,nll` (`paddock train`).
    Offline,
    /// Those and `replay_rows,new_samples` (`paddock trainer`).
    Online,
}

impl Layout {
    fn header(self) -> &'static [&'static str] {
        match self {
            Self::Offline => &["step", "split", "loss", "mae", "nll"],
            Self::Online => &[
                "step",
                "split",
                "loss",
                "mae",
                "nll",
                "replay_rows",
                "new_samples",
            ],
        }
    }
}

/// Appends rows to a `metrics.csv` (the header once, on a new file).
pub struct MetricsWriter {
    csv: csv::Writer<File>,
    layout: Layout,
}

impl MetricsWriter {
    /// A new file (`append`: continue an existing one, as a resumed trainer does).
    pub fn open(path: &Path, layout: Layout, append: bool) -> Result<Self> {
        let fresh = !append || !path.exists() || std::fs::metadata(path)?.len() == 0;
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(append)
            .write(true)
            .truncate(!append)
            .open(path)
            .with_context(|| format!("{}: cannot open", path.display()))?;
        let mut csv = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(file);
        if fresh {
            csv.write_record(layout.header())?;
        }
        Ok(Self { csv, layout })
    }

    pub fn write(&mut self, row: &MetricsRow) -> Result<()> {
        let split = match row.split {
            Split::Train => "train",
            Split::Val => "val",
        };
        let opt = |v: Option<u64>| v.map(|v| v.to_string()).unwrap_or_default();
        let mut fields = vec![
            row.step.to_string(),
            split.to_string(),
            row.loss.to_string(),
            row.mae.to_string(),
            row.nll.to_string(),
        ];
        if self.layout == Layout::Online {
            fields.push(opt(row.replay_rows.map(|r| r as u64)));
            fields.push(opt(row.new_samples));
        }
        Ok(self.csv.write_record(&fields)?)
    }

    pub fn flush(&mut self) -> Result<()> {
        Ok(self.csv.flush()?)
    }
}

/// Every row of a `metrics.csv` (or of `DIR/metrics.csv` for a folder).
pub fn read(path: &Path) -> Result<Vec<MetricsRow>> {
    let p = if path.is_dir() {
        path.join("metrics.csv")
    } else {
        path.to_path_buf()
    };
    let mut r =
        csv::Reader::from_path(&p).with_context(|| format!("{}: cannot read", p.display()))?;
    r.deserialize()
        .enumerate()
        .map(|(i, row)| row.with_context(|| format!("{}: row {}", p.display(), i + 2)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(step: u64, split: Split, online: bool) -> MetricsRow {
        MetricsRow {
            step,
            split,
            loss: 0.5,
            mae: 0.01 * step as f64,
            nll: -1.0,
            replay_rows: online.then_some(100),
            new_samples: online.then_some(50 * step),
        }
    }

    #[test]
    fn offline_and_online_rows_read_back_and_appending_keeps_one_header() {
        let dir = std::env::temp_dir().join(format!("trainer-metrics-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("metrics.csv");
        let mut w = MetricsWriter::open(&p, Layout::Offline, false).unwrap();
        w.write(&row(1, Split::Train, false)).unwrap();
        w.write(&row(1, Split::Val, false)).unwrap();
        w.flush().unwrap();
        drop(w);
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(
            text.starts_with("step,split,loss,mae,nll\n1,train,"),
            "{text}"
        );
        let offline = read(&p).unwrap();
        assert_eq!(
            offline,
            vec![row(1, Split::Train, false), row(1, Split::Val, false)]
        );
        let online = dir.join("online.csv");
        for append in [false, true] {
            let mut w = MetricsWriter::open(&online, Layout::Online, append).unwrap();
            w.write(&row(2, Split::Train, true)).unwrap();
            w.flush().unwrap();
        }
        let text = std::fs::read_to_string(&online).unwrap();
        assert!(
            text.starts_with("step,split,loss,mae,nll,replay_rows,new_samples\n"),
            "{text}"
        );
        assert_eq!(
            text.matches("step,").count(),
            1,
            "one header after appending"
        );
        assert_eq!(read(&online).unwrap(), vec![row(2, Split::Train, true); 2]);
        std::fs::write(&p, "step,split\nx,train\n").unwrap();
        let e = format!("{:#}", read(&p).unwrap_err());
        assert!(e.contains("row 2"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
