//! Where and from what a run was made: summary.json's `provenance`, so that a
//! result can be traced to its machine, build, command and config.

use serde::Serialize;

/// The version of summary.json's layout: raised whenever a key changes meaning
/// or goes away (added keys keep it).
pub const SCHEMA_VERSION: u32 = 2;

/// The build: package version and git commit (`-modified`: uncommitted changes).
pub const VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), " (", env!("AGV_GIT_COMMIT"), ")");

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Provenance {
    /// When the summary was written, UTC (ISO 8601).
    pub created_utc: String,
    pub host: String,
    pub cpu_model: String,
    /// Cores this process may run on.
    pub cpu_cores: usize,
    pub kernel: String,
    /// The orchestrator's version and git commit.
    pub version: String,
    pub command_line: Vec<String>,
    /// The config as read, after `--set` (command-line options such as
    /// `--agents`, `--seed` and `--solver` are in the summary's own keys).
    pub config_toml: String,
}

impl Provenance {
    /// This machine, this build, this process's command line, and `config_toml`.
    pub fn here(config_toml: &str) -> Self {
        let read = |p: &str| std::fs::read_to_string(p).unwrap_or_default();
        let cpu_model = read("/proc/cpuinfo")
            .lines()
            .find_map(|l| l.strip_prefix("model name"))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
            .unwrap_or_default();
        Self {
            created_utc: utc_now(),
            host: read("/proc/sys/kernel/hostname").trim().to_string(),
            cpu_model,
            cpu_cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            kernel: read("/proc/sys/kernel/osrelease").trim().to_string(),
            version: VERSION.to_string(),
            command_line: std::env::args().collect(),
            config_toml: config_toml.to_string(),
        }
    }
}

/// Now, UTC, as `YYYY-MM-DDTHH:MM:SSZ`.
fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    utc(secs)
}

/// Seconds since 1970 as a UTC date and time (the civil-from-days algorithm:
/// days counted in 400-year eras of 146097 days, from 0000-03-01).
fn utc(secs: u64) -> String {
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + (m <= 2) as i64;
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_dates_are_civil_dates() {
        assert_eq!(utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc(1_796_645_000), "2026-12-07T12:03:20Z");
        assert_eq!(utc(4_107_542_399), "2100-02-28T23:59:59Z");
    }

    #[test]
    fn provenance_names_this_build() {
        let p = Provenance::here("x = 1\n");
        assert!(p.version.starts_with(env!("CARGO_PKG_VERSION")));
        assert!(p.cpu_cores >= 1);
        assert_eq!(p.config_toml, "x = 1\n");
        assert!(p.created_utc.ends_with('Z'));
    }
}
