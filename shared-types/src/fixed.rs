//! A vector with a fixed capacity and a count: the only collection allowed in a
//! message. Pushing past capacity is refused and reported, never a panic.

#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;

#[derive(Debug, Clone, Copy)]
#[repr(C)]
pub struct FixedVec<T: Copy + Default, const N: usize> {
    len: u32,
    items: [T; N],
}

// SAFETY: a `FixedVec` is `#[repr(C)]`, holds no pointers and consists only of a
// `u32` and an array of `T`, which is itself `ZeroCopySend`.
#[cfg(feature = "zero-copy")]
unsafe impl<T: Copy + Default + ZeroCopySend, const N: usize> ZeroCopySend for FixedVec<T, N> {}

impl<T: Copy + Default, const N: usize> Default for FixedVec<T, N> {
    fn default() -> Self {
        Self {
            len: 0,
            items: [T::default(); N],
        }
    }
}

impl<T: Copy + Default, const N: usize> FixedVec<T, N> {
    pub const CAPACITY: usize = N;

    pub fn new() -> Self {
        Self::default()
    }

    /// Appends `item`; returns `false` (and drops it) when full.
    pub fn push(&mut self, item: T) -> bool {
        let n = self.len as usize;
        if n >= N {
            return false;
        }
        self.items[n] = item;
        self.len += 1;
        true
    }

    /// The stored count as received; may exceed `N` in a corrupted message,
    /// which `as_slice` never trusts.
    pub fn raw_len(&self) -> u32 {
        self.len
    }

    pub fn len(&self) -> usize {
        (self.len as usize).min(N)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn clear(&mut self) {
        self.len = 0;
    }

    pub fn as_slice(&self) -> &[T] {
        &self.items[..self.len()]
    }

    pub fn as_mut_slice(&mut self) -> &mut [T] {
        let n = self.len();
        &mut self.items[..n]
    }

    pub fn iter(&self) -> std::slice::Iter<'_, T> {
        self.as_slice().iter()
    }

    /// Builds from a slice, keeping at most `N` items; returns the vector and how
    /// many items did not fit.
    pub fn from_slice_truncated(items: &[T]) -> (Self, usize) {
        let mut v = Self::new();
        for &it in items.iter().take(N) {
            v.push(it);
        }
        (v, items.len().saturating_sub(N))
    }
}

impl<T: Copy + Default + PartialEq, const N: usize> PartialEq for FixedVec<T, N> {
    fn eq(&self, other: &Self) -> bool {
        self.as_slice() == other.as_slice()
    }
}

impl<'a, T: Copy + Default, const N: usize> IntoIterator for &'a FixedVec<T, N> {
    type Item = &'a T;
    type IntoIter = std::slice::Iter<'a, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}
