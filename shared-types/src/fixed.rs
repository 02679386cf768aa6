//! A vector with a fixed capacity and a count: the only collection allowed in a
//! message. Pushing past capacity is refused and reported, never a panic.
//!
//! Its bytes cross processes and hosts, so the compiler proves its layout:
//! `FixedVec<T, N>` is `#[repr(transparent)]` over a storage struct that
//! [`fixed_slots!`](crate::fixed_slots) declares for each `(T, N)` a message
//! holds, `#[repr(C)]`, its padding an explicit field, deriving zerocopy's
//! traits (whose `IntoBytes` refuses a struct with padding). One concrete
//! struct per use, because zerocopy cannot check the padding of a generic
//! `#[repr(C)]` struct.

#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;
use zerocopy::{FromBytes, FromZeros, Immutable, IntoBytes, KnownLayout};

/// An item type that `FixedVec<Self, N>` can hold: its storage is declared
/// (`fixed_slots!`).
pub trait Slots<const N: usize>: Copy + Default {
    type Storage: Copy + FromBytes + IntoBytes + KnownLayout + Immutable + Storage<Self>;
}

/// A storage struct's count and slots (implemented by `fixed_slots!`).
pub trait Storage<T> {
    fn count(&self) -> u32;
    fn set_count(&mut self, count: u32);
    fn slots(&self) -> &[T];
    fn slots_mut(&mut self) -> &mut [T];
}

/// Declares the storage of `FixedVec<$item, $cap>`: a `u32` count, the
/// padding that aligns the slots as an explicit field, `$cap` slots; extra
/// attributes (`#[derive(ZeroCopySend)]`) are passed on.
#[macro_export]
macro_rules! fixed_slots {
    ($(#[$m:meta])* $name:ident: [$item:ty; $cap:expr]) => {
        #[derive(Clone, Copy, $crate::zerocopy::FromBytes, $crate::zerocopy::IntoBytes,
            $crate::zerocopy::KnownLayout, $crate::zerocopy::Immutable)]
        $(#[$m])*
        #[repr(C)]
        pub struct $name {
            count: u32,
            pad: [u8; if core::mem::align_of::<$item>() > 4 {
                core::mem::align_of::<$item>() - 4
            } else {
                0
            }],
            slots: [$item; $cap],
        }

        impl $crate::fixed::Storage<$item> for $name {
            fn count(&self) -> u32 {
                self.count
            }
            fn set_count(&mut self, count: u32) {
                self.count = count;
            }
            fn slots(&self) -> &[$item] {
                &self.slots
            }
            fn slots_mut(&mut self) -> &mut [$item] {
                &mut self.slots
            }
        }

        impl $crate::fixed::Slots<{ $cap }> for $item {
            type Storage = $name;
        }
    };
}

#[derive(Clone, Copy, FromBytes, IntoBytes, KnownLayout, Immutable)]
#[repr(transparent)]
pub struct FixedVec<T: Slots<N>, const N: usize>(T::Storage);

// SAFETY: a `FixedVec` is `#[repr(transparent)]` over its storage, a
// `#[repr(C)]` struct of a `u32`, bytes and an array of `T`, holding no
// pointers, which is `ZeroCopySend` itself.
#[cfg(feature = "zero-copy")]
unsafe impl<T: Slots<N>, const N: usize> ZeroCopySend for FixedVec<T, N> where
    T::Storage: ZeroCopySend
{
}

impl<T: Slots<N>, const N: usize> Default for FixedVec<T, N> {
    fn default() -> Self {
        Self(T::Storage::new_zeroed())
    }
}

impl<T: Slots<N> + std::fmt::Debug, const N: usize> std::fmt::Debug for FixedVec<T, N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list().entries(self.as_slice()).finish()
    }
}

impl<T: Slots<N>, const N: usize> FixedVec<T, N> {
    pub const CAPACITY: usize = N;

    pub fn new() -> Self {
        Self::default()
    }

    /// Appends `item`; returns `false` (and drops it) when full.
    pub fn push(&mut self, item: T) -> bool {
        let n = self.len();
        if n >= N {
            return false;
        }
        self.0.slots_mut()[n] = item;
        self.0.set_count(n as u32 + 1);
        true
    }

    /// The stored count as received; may exceed `N` in a corrupted message,
    /// which `as_slice` never trusts.
    pub fn raw_len(&self) -> u32 {
        self.0.count()
    }

    /// Sets the stored count as is, past the capacity too: a count no honest
    /// sender writes (fault injection and the receivers' tests).
    pub fn set_raw_len(&mut self, count: u32) {
        self.0.set_count(count);
    }

    pub fn len(&self) -> usize {
        (self.raw_len() as usize).min(N)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn clear(&mut self) {
        self.0.set_count(0);
    }

    pub fn as_slice(&self) -> &[T] {
        &self.0.slots()[..self.len()]
    }

    pub fn as_mut_slice(&mut self) -> &mut [T] {
        let n = self.len();
        &mut self.0.slots_mut()[..n]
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

impl<T: Slots<N> + PartialEq, const N: usize> PartialEq for FixedVec<T, N> {
    fn eq(&self, other: &Self) -> bool {
        self.as_slice() == other.as_slice()
    }
}

impl<'a, T: Slots<N>, const N: usize> IntoIterator for &'a FixedVec<T, N> {
    type Item = &'a T;
    type IntoIter = std::slice::Iter<'a, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ResourceId, MAX_CANDIDATES};

    /// Full is full, a count beyond the capacity (a corrupted message) is
    /// never trusted, and the bytes are the storage's, no more.
    #[test]
    fn capacity_and_count_hold_against_lies() {
        let mut v: FixedVec<ResourceId, MAX_CANDIDATES> = FixedVec::new();
        for k in 0..MAX_CANDIDATES {
            assert!(v.push(ResourceId(k as u8)));
        }
        assert!(!v.push(ResourceId(99)));
        assert_eq!(v.len(), MAX_CANDIDATES);
        v.set_raw_len(1000);
        assert_eq!((v.raw_len(), v.len()), (1000, MAX_CANDIDATES));
        assert_eq!(v.as_slice().last(), Some(&ResourceId(7)));
        assert_eq!(v.as_bytes().len(), 4 + MAX_CANDIDATES);
        let back = FixedVec::<ResourceId, MAX_CANDIDATES>::read_from_bytes(v.as_bytes())
            .expect("as long as the vector");
        assert_eq!(back.raw_len(), 1000);
    }
}
