//! Which vector kernels the numerics run on, and choosing one.
//!
//! The dense kernels (`traj_opt::kernels`, the mixture's E-step) have AVX-512, AVX2 and portable
//! versions, picked once at run time by what the CPU supports. They agree to rounding, not to the
//! bit (fused multiply-adds and another summation order), so a bit-exact replay of a recorded run
//! must use the recorded choice: [`active`] is what a run records, [`force`] what a replay sets
//! before it computes anything.

use core::fmt;

/// A kernel choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    /// AVX-512F + AVX-512VL (with AVX2 and FMA).
    Avx512,
    /// AVX2 + FMA.
    Avx2,
    /// No vector extension beyond the baseline target.
    Portable,
}

impl Kernels {
    /// The name a run directory records: `avx512`, `avx2` or `portable`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Avx512 => "avx512",
            Self::Avx2 => "avx2",
            Self::Portable => "portable",
        }
    }

    /// From [`Self::name`].
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "avx512" => Self::Avx512,
            "avx2" => Self::Avx2,
            "portable" => Self::Portable,
            _ => return None,
        })
    }

    fn width(self) -> u8 {
        match self {
            Self::Portable => 0,
            Self::Avx2 => 1,
            Self::Avx512 => 2,
        }
    }
}

impl fmt::Display for Kernels {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A choice this CPU cannot run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("this CPU cannot run the {wanted} kernels (it supports {supported} at most)")]
pub struct Unsupported {
    /// Asked for.
    pub wanted: Kernels,
    /// The widest this CPU runs.
    pub supported: Kernels,
}

/// The widest choice this CPU supports.
pub fn detected() -> Kernels {
    #[cfg(target_arch = "x86_64")]
    {
        from_level(crate::traj_opt::kernels::detected_simd_level())
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        Kernels::Portable
    }
}

/// The choice in use (detected at first use, unless [`force`]d).
pub fn active() -> Kernels {
    #[cfg(target_arch = "x86_64")]
    {
        from_level(crate::traj_opt::kernels::simd_level())
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        Kernels::Portable
    }
}

/// Uses `k` from now on, for the whole process; refuses one wider than the CPU supports.
pub fn force(k: Kernels) -> Result<(), Unsupported> {
    let supported = detected();
    if k.width() > supported.width() {
        return Err(Unsupported {
            wanted: k,
            supported,
        });
    }
    #[cfg(target_arch = "x86_64")]
    {
        use crate::traj_opt::kernels::{SimdLevel, force_simd_level};
        force_simd_level(match k {
            Kernels::Avx512 => SimdLevel::Avx512,
            Kernels::Avx2 => SimdLevel::Avx2,
            Kernels::Portable => SimdLevel::Baseline,
        });
    }
    Ok(())
}

#[cfg(target_arch = "x86_64")]
fn from_level(l: crate::traj_opt::kernels::SimdLevel) -> Kernels {
    use crate::traj_opt::kernels::SimdLevel;
    match l {
        SimdLevel::Avx512 => Kernels::Avx512,
        SimdLevel::Avx2 => Kernels::Avx2,
        SimdLevel::Baseline => Kernels::Portable,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_a_wider_choice_than_the_cpu_is_refused() {
        for k in [Kernels::Avx512, Kernels::Avx2, Kernels::Portable] {
            assert_eq!(Kernels::parse(k.name()), Some(k));
        }
        assert_eq!(Kernels::parse("sse"), None);
        let best = detected();
        if best != Kernels::Avx512 {
            let e = force(Kernels::Avx512).unwrap_err();
            assert_eq!(e.supported, best);
        }
        // Forcing what the CPU has is accepted and takes effect.
        force(best).unwrap();
        assert_eq!(active(), best);
    }
}
