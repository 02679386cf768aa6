//! The M.O.R.M. level as the orchestrator plays it: resource queues and the
//! waiting times it publishes (algorithm.md §1).
//!
//! FIFO reading: each resource is free from `F_b`; an agent arriving at `t_a` is
//! done at `ct = max(t_a, F_b) + opt`, and `F_b := ct`; the published wait at `t`
//! is `max(0, F_b - t)`. Fixed mode: every arrival waits the resource's fixed
//! `w_b` (the 4-agent scenario), `ct = t_a + w_b + opt`.

use scenario::config::QueueMode;

#[derive(Debug, Clone)]
pub struct Morm {
    mode: QueueMode,
    /// FIFO: time each resource becomes free. Fixed: the fixed waits.
    free_at_s: Vec<f64>,
}

impl Morm {
    pub fn new(mode: QueueMode, initial_wait_s: &[f64]) -> Self {
        Self {
            mode,
            free_at_s: initial_wait_s.to_vec(),
        }
    }

    /// Waiting time `w_b` published at `t`.
    pub fn waits(&self, t: f64, out: &mut Vec<f64>) {
        out.clear();
        out.extend(self.free_at_s.iter().map(|&f| match self.mode {
            QueueMode::Fifo => (f - t).max(0.0),
            QueueMode::Fixed => f,
        }));
    }

    /// The completion time an arrival at `b` at `t_a` would get now (no state
    /// change): the ideal completion `ct_bar` of (25) uses it.
    pub fn completion_if_arriving(&self, b: usize, t_a: f64, opt_s: f64) -> f64 {
        match self.mode {
            QueueMode::Fifo => t_a.max(self.free_at_s[b]) + opt_s,
            QueueMode::Fixed => t_a + self.free_at_s[b] + opt_s,
        }
    }

    /// An agent reached resource `b` at `t_a`; returns its completion time.
    pub fn arrive(&mut self, b: usize, t_a: f64, opt_s: f64) -> f64 {
        match self.mode {
            QueueMode::Fifo => {
                let ct = self.completion_if_arriving(b, t_a, opt_s);
                self.free_at_s[b] = ct;
                ct
            }
            QueueMode::Fixed => self.completion_if_arriving(b, t_a, opt_s),
        }
    }
}

impl Morm {
    /// Resource `b` is down over `[at, at + d)` (FIFO; algorithm.md §10): the
    /// operation under way is interrupted and resumes after the repair
    /// (preempt-resume), so everything queued there finishes `d` later; the
    /// resource is free again at `max(F_b, at) + d`.
    pub fn break_down(&mut self, b: usize, at: f64, d: f64) {
        if let (QueueMode::Fifo, Some(f)) = (self.mode, self.free_at_s.get_mut(b)) {
            *f = f.max(at) + d;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fifo_queue_orders_arrivals() {
        let mut m = Morm::new(QueueMode::Fifo, &[5.0]);
        let mut w = Vec::new();
        m.waits(2.0, &mut w);
        assert_eq!(w, vec![3.0]);
        assert_eq!(m.arrive(0, 3.0, 2.0), 7.0); // waits for the initial queue
        assert_eq!(m.arrive(0, 4.0, 2.0), 9.0); // waits for the first agent
        assert_eq!(m.arrive(0, 20.0, 2.0), 22.0); // resource idle
        m.waits(21.0, &mut w);
        assert_eq!(w, vec![1.0]);
    }

    #[test]
    fn a_breakdown_delays_the_queue() {
        let mut m = Morm::new(QueueMode::Fifo, &[0.0]);
        assert_eq!(m.arrive(0, 0.0, 10.0), 10.0);
        m.break_down(0, 4.0, 30.0); // under way: resumes after the repair
        assert_eq!(m.arrive(0, 5.0, 2.0), 42.0);
        let mut idle = Morm::new(QueueMode::Fifo, &[0.0]);
        idle.break_down(0, 50.0, 30.0);
        let mut w = Vec::new();
        idle.waits(60.0, &mut w);
        assert_eq!(w, vec![20.0]);
    }

    #[test]
    fn fixed_waits_add() {
        let mut m = Morm::new(QueueMode::Fixed, &[6.1]);
        assert!((m.arrive(0, 3.0, 1.1) - 10.2).abs() < 1e-12);
        assert!((m.arrive(0, 3.0, 1.1) - 10.2).abs() < 1e-12);
        let mut w = Vec::new();
        m.waits(100.0, &mut w);
        assert_eq!(w, vec![6.1]);
    }
}
