//! The timings and counts of every update, kept as the run goes, and the
//! load the run carried.

use serde::Serialize;

use crate::cycle::CycleRecord;

/// The load a run carried: how many agents were navigating (on the floor,
/// planning) in an update, and how many of them searched in each step. A
/// fleet of N processes whose agents are released a few seconds apart never
/// has N on the floor at once: this is what its timings measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Load {
    /// The most agents navigating in one update.
    pub navigating_peak: u32,
    /// The median over the updates with at least one navigating agent.
    pub navigating_p50: u32,
    /// The most agents whose step 1 (OPT1) searched in one update.
    pub searching_step1_peak: u32,
    /// The most agents whose step 2 (OPT2) searched in one update.
    pub searching_step2_peak: u32,
}

/// The timings and counts of every update and every agent report, kept as the
/// run goes (a shift keeps no other record of its updates: they stream).
#[derive(Debug, Clone, Default)]
pub struct Tally {
    /// Updates recorded.
    pub updates: u64,
    /// Agent reports (one per navigating agent per update).
    pub agent_updates: u64,
    /// Steps that searched.
    pub(crate) step1_us: Vec<u64>,
    pub(crate) step2_us: Vec<u64>,
    /// Step 1 + step 2 of the reports where either searched (step_times.svg).
    pub steps_us: Vec<u64>,
    /// Step 1 + step 2 of every report.
    pub reports_us: Vec<u64>,
    /// Steps that did not.
    pub(crate) step1_idle: u64,
    pub(crate) step2_idle: u64,
    pub(crate) supervisor_us: Vec<u64>,
    pub(crate) cycle_us: Vec<u64>,
    pub(crate) max_conflicts: u32,
    pub(crate) max_neighbours: u32,
    pub(crate) safety_stops: u64,
    /// Updates longer than `T_c`.
    pub(crate) misses: u64,
    /// Agent steps that missed their deadline (realtime).
    pub(crate) step_misses: u64,
    pub(crate) max_violation_m: f64,
    /// Agents navigating in each update that had any, counted by value.
    pub(crate) navigating: crate::metrics::Counts,
    pub(crate) load: Load,
}

impl Tally {
    /// Counts one update.
    pub fn add(&mut self, c: &CycleRecord, t_c_s: f64) {
        let t_c_us = (t_c_s * 1e6).round() as u64;
        self.updates += 1;
        self.agent_updates += c.agents.len() as u64;
        self.supervisor_us.push(c.supervisor_us);
        self.cycle_us.push(c.cycle_us);
        self.misses += (c.cycle_us > t_c_us) as u64;
        let navigating = c.agents.len() as u32;
        if navigating > 0 {
            self.navigating.extend(&[navigating as u64]);
        }
        let searched = |f: fn(&engines::engine::AgentReport) -> bool| {
            c.agents.iter().filter(|&a| f(a)).count() as u32
        };
        let l = &mut self.load;
        l.navigating_peak = l.navigating_peak.max(navigating);
        l.searching_step1_peak = l.searching_step1_peak.max(searched(|a| a.searched_step1));
        l.searching_step2_peak = l.searching_step2_peak.max(searched(|a| a.searched_step2));
        for a in &c.agents {
            match a.searched_step1 {
                true => self.step1_us.push(a.step1_us),
                false => self.step1_idle += 1,
            }
            match a.searched_step2 {
                true => self.step2_us.push(a.step2_us),
                false => self.step2_idle += 1,
            }
            if a.searched_step1 || a.searched_step2 {
                self.steps_us.push(a.step1_us + a.step2_us);
            }
            self.reports_us.push(a.step1_us + a.step2_us);
            self.max_conflicts = self.max_conflicts.max(a.conflicts);
            self.max_neighbours = self.max_neighbours.max(a.neighbours);
            self.safety_stops += a.stopped as u64;
            self.step_misses += (a.missed_step1 || a.missed_step2) as u64;
            self.max_violation_m = self.max_violation_m.max(a.violation);
        }
    }
}
