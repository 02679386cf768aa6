//! How long a solver may search. The planning core reads no clock: a budget is
//! asked between iterations, and the runtime that owns the clock implements it.

pub trait Budget {
    /// `true` once the solver must return its best-so-far.
    fn exhausted(&mut self) -> bool;
}

/// No limit beyond the solver's iteration count (the default: results depend only
/// on the seed, on any machine).
pub struct Unlimited;

impl Budget for Unlimited {
    fn exhausted(&mut self) -> bool {
        false
    }
}

impl<F: FnMut() -> bool> Budget for F {
    fn exhausted(&mut self) -> bool {
        self()
    }
}
