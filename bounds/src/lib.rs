//! The ranges of Paddock's config fields, checked one way.
//!
//! Every config type (race, tournament, league, vehicle, LiDAR, CBF, agent
//! parameters, command-line flags) checks each numeric field when it is
//! loaded, with [`Fields`]: a value outside its range is an [`Invalid`]
//! naming the field, the value and the range; the loader adds the file
//! ([`Invalid::in_file`]). The command line exits with code 2 on an
//! [`Invalid`] anywhere in an error's chain, before anything starts.
//!
//! ```
//! let f = bounds::Fields::new("lidar");
//! assert!(f.int("beams", 1080, 1, 8192).is_ok());
//! let e = f.positive("fov", -1.0, 6.3).unwrap_err().in_file("race.toml".as_ref());
//! assert_eq!(e.to_string(), "race.toml: lidar.fov = -1: expected a number in (0, 6.3]");
//! ```

use std::fmt::Display;
use std::path::{Path, PathBuf};

/// A config that cannot be used, said in one line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Invalid {
    #[error("{}{field} = {value}: expected {expected}", prefix(file))]
    Field {
        file: Option<PathBuf>,
        field: String,
        value: String,
        expected: String,
    },
    /// Unreadable, not TOML, an unknown key, a missing file it names, ...
    #[error("{}{message}", prefix(file))]
    Config {
        file: Option<PathBuf>,
        message: String,
    },
}

fn prefix(file: &Option<PathBuf>) -> String {
    file.as_ref()
        .map(|f| format!("{}: ", f.display()))
        .unwrap_or_default()
}

impl Invalid {
    /// A config problem that is not one field's range.
    pub fn config(message: impl Into<String>) -> Self {
        Self::Config {
            file: None,
            message: message.into(),
        }
    }

    /// The same, naming the file it is in (the first file named wins).
    pub fn in_file(self, path: &Path) -> Self {
        match self {
            Self::Field {
                file: None,
                field,
                value,
                expected,
            } => Self::Field {
                file: Some(path.to_path_buf()),
                field,
                value,
                expected,
            },
            Self::Config {
                file: None,
                message,
            } => Self::Config {
                file: Some(path.to_path_buf()),
                message,
            },
            named => named,
        }
    }

    /// The same, its field under `prefix` (`cars[2].params`).
    pub fn under(self, prefix: &str) -> Self {
        match self {
            Self::Field {
                file,
                field,
                value,
                expected,
            } => Self::Field {
                file,
                field: join(prefix, &field),
                value,
                expected,
            },
            Self::Config { file, message } => Self::Config {
                file,
                message: format!("{prefix}: {message}"),
            },
        }
    }
}

fn join(prefix: &str, field: &str) -> String {
    if prefix.is_empty() {
        field.to_string()
    } else {
        format!("{prefix}.{field}")
    }
}

/// Checks the fields of one config table (`prefix`: where it sits).
#[derive(Debug, Clone)]
pub struct Fields {
    prefix: String,
}

impl Fields {
    pub fn new(prefix: impl Into<String>) -> Self {
        Self {
            prefix: prefix.into(),
        }
    }

    /// The checks of a table inside this one.
    pub fn nested(&self, name: &str) -> Self {
        Self::new(join(&self.prefix, name))
    }

    /// An error on `field` with this value and expectation.
    pub fn invalid(&self, field: &str, value: impl Display, expected: impl Display) -> Invalid {
        Invalid::Field {
            file: None,
            field: join(&self.prefix, field),
            value: value.to_string(),
            expected: expected.to_string(),
        }
    }

    /// A finite number in `[lo, hi]`.
    pub fn float(&self, field: &str, v: f64, lo: f64, hi: f64) -> Result<(), Invalid> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(())
        } else {
            Err(self.invalid(field, v, format!("a number in [{lo}, {hi}]")))
        }
    }

    /// A finite number in `(0, hi]`.
    pub fn positive(&self, field: &str, v: f64, hi: f64) -> Result<(), Invalid> {
        if v.is_finite() && v > 0.0 && v <= hi {
            Ok(())
        } else {
            Err(self.invalid(field, v, format!("a number in (0, {hi}]")))
        }
    }

    /// A finite number.
    pub fn finite(&self, field: &str, v: f64) -> Result<(), Invalid> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(self.invalid(field, v, "a finite number"))
        }
    }

    /// An integer in `[lo, hi]`.
    pub fn int<T>(&self, field: &str, v: T, lo: T, hi: T) -> Result<(), Invalid>
    where
        T: PartialOrd + Display + Copy,
    {
        if v >= lo && v <= hi {
            Ok(())
        } else {
            Err(self.invalid(field, v, format!("an integer in [{lo}, {hi}]")))
        }
    }

    /// `lo_field` < `hi_field`.
    pub fn ordered(&self, lo_field: &str, lo: f64, hi_field: &str, hi: f64) -> Result<(), Invalid> {
        if lo < hi {
            Ok(())
        } else {
            Err(self.invalid(
                lo_field,
                lo,
                format!("less than {} = {hi}", join(&self.prefix, hi_field)),
            ))
        }
    }
}

/// The first [`Invalid`] in an error's chain, if any.
pub fn find<'a>(mut e: Option<&'a (dyn std::error::Error + 'static)>) -> Option<&'a Invalid> {
    while let Some(err) = e {
        if let Some(i) = err.downcast_ref::<Invalid>() {
            return Some(i);
        }
        e = err.source();
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_of_bad_number_is_refused_with_its_range() {
        let f = Fields::new("race");
        assert!(f.float("x", f64::NAN, 0.0, 1.0).is_err());
        assert!(f.float("x", f64::INFINITY, 0.0, 1.0).is_err());
        assert!(f.float("x", 1.0, 0.0, 1.0).is_ok());
        assert!(f.positive("x", 0.0, 1.0).is_err());
        assert!(f.int("laps", 0u32, 1, 100).is_err());
        let e = f
            .nested("lidar")
            .int("beams", 100_000_000usize, 1, 8192)
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "race.lidar.beams = 100000000: expected an integer in [1, 8192]"
        );
        let e = f
            .ordered("s_min", 0.5, "s_max", 0.1)
            .unwrap_err()
            .under("cars[1]");
        assert_eq!(
            e.in_file(Path::new("a.toml"))
                .in_file(Path::new("b.toml"))
                .to_string(),
            "a.toml: cars[1].race.s_min = 0.5: expected less than race.s_max = 0.1"
        );
        let chained = anyhow_like(Invalid::config("bad"));
        assert_eq!(find(Some(chained.as_ref())), Some(&Invalid::config("bad")));
    }

    fn anyhow_like(e: Invalid) -> Box<dyn std::error::Error + 'static> {
        #[derive(Debug, thiserror::Error)]
        #[error("while loading")]
        struct Outer(#[source] Invalid);
        Box::new(Outer(e))
    }
}
