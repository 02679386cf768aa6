//! The solver configuration as it travels in the setup, and back.

use agent::panoc::PanocConfig;
use agent::problem::Sampling;
use agent::pso::PsoConfig;
use agent::solver::SolverKind;
use agent::SolverConfig;
use wire::msg::SolverSettings;

/// `SolverConfig` as it travels in the setup (every field: adding one to the
/// solver's config fails to compile here until it travels too).
/// The solver kind travels as an integer (0: PSO, 1: PANOC), PANOC's settings
/// in their own named fields.
pub fn solver_settings(c: &SolverConfig) -> SolverSettings {
    let SolverConfig {
        kind,
        panoc,
        pso:
            PsoConfig {
                particles,
                iterations,
                inertia,
                cognitive,
                social,
            },
        sampling:
            Sampling {
                path_samples,
                conflict_samples,
                window_samples,
                due_weight,
                relaxed_weight,
                pass_side_weight,
            },
    } = *c;
    SolverSettings {
        particles: particles as u32,
        iterations: iterations as u32,
        path_samples: path_samples as u32,
        conflict_samples: conflict_samples as u32,
        window_samples: window_samples as u32,
        kind: match kind {
            SolverKind::Pso => 0,
            SolverKind::Panoc => 1,
        },
        inertia,
        cognitive,
        social,
        due_weight,
        relaxed_weight,
        pass_side_weight,
        panoc_starts: panoc.starts as u32,
        panoc_iterations: panoc.iterations as u32,
        panoc_rounds: panoc.rounds as u32,
        panoc_lbfgs_memory: panoc.lbfgs_memory as u32,
        panoc_rescue: panoc.rescue as u32,
        reserved: 0,
        panoc_weight: panoc.weight,
        panoc_weight_growth: panoc.weight_growth,
        panoc_tolerance: panoc.tolerance,
        panoc_margin_m: panoc.margin_m,
        panoc_proximal: panoc.proximal,
    }
}

/// The inverse of [`solver_settings`].
pub fn solver_config(s: &SolverSettings) -> SolverConfig {
    SolverConfig {
        kind: if s.kind == 1 {
            SolverKind::Panoc
        } else {
            SolverKind::Pso
        },
        panoc: PanocConfig {
            starts: s.panoc_starts as usize,
            iterations: s.panoc_iterations as usize,
            rounds: s.panoc_rounds as usize,
            weight: s.panoc_weight,
            weight_growth: s.panoc_weight_growth,
            tolerance: s.panoc_tolerance,
            lbfgs_memory: s.panoc_lbfgs_memory as usize,
            margin_m: s.panoc_margin_m,
            proximal: s.panoc_proximal,
            rescue: s.panoc_rescue != 0,
        },
        pso: PsoConfig {
            particles: s.particles as usize,
            iterations: s.iterations as usize,
            inertia: s.inertia,
            cognitive: s.cognitive,
            social: s.social,
        },
        sampling: Sampling {
            path_samples: s.path_samples as usize,
            conflict_samples: s.conflict_samples as usize,
            window_samples: s.window_samples as usize,
            due_weight: s.due_weight,
            relaxed_weight: s.relaxed_weight,
            pass_side_weight: s.pass_side_weight,
        },
    }
}
