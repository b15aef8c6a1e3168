//! The one CPU-feature module of ndt-transformer: every SIMD path of every crate (the sampler's
//! radius query, the attention and packed eval kernels of the network, the index's distance
//! products) asks [`isa`] which instruction-set level to run, so a kernel never runs on a
//! feature set its gate did not check.
//!
//! Levels ([`Isa`], ordered): [`Isa::Portable`] (baseline target features, any CPU),
//! [`Isa::Avx2`] (x86-64 AVX2 + FMA), [`Isa::Avx512`] (x86-64 AVX-512F/VL/DQ/BW + AVX2 + FMA +
//! BMI2). Detection runs once per process ([`detected`]); the environment variable
//! `NDT_ISA=avx512|avx2|portable` lowers the level every kernel uses ([`isa`]), so a machine
//! with AVX-512 also runs and times the AVX2 and portable paths. A level the CPU lacks is never
//! used: asking for it through `NDT_ISA` prints one warning and keeps the detected level, and
//! [`require_env`] turns that into an error for test suites that must run the path they name.
//!
//! ```
//! let isa = ndt_cpu::isa();
//! assert!(isa <= ndt_cpu::detected());
//! // Every level at or below the detected one can run here (tests run them all).
//! assert!(ndt_cpu::runnable().contains(&ndt_cpu::Isa::Portable));
//! ```

// The README's example runs as a doc test, so it cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctest;

use std::fmt;
use std::str::FromStr;
use std::sync::OnceLock;

/// An instruction-set level of the SIMD kernels, lowest first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Isa {
    /// Baseline target features only (SSE2 on x86-64, NEON on aarch64): any CPU.
    Portable,
    /// x86-64 with AVX2 and FMA (16 ymm registers).
    Avx2,
    /// x86-64 with AVX-512F, VL, DQ, BW, plus AVX2, FMA and BMI2 (32 zmm registers).
    Avx512,
}

impl Isa {
    /// Every level, lowest first.
    pub const ALL: [Isa; 3] = [Isa::Portable, Isa::Avx2, Isa::Avx512];

    /// The name `NDT_ISA` and reports use: `portable`, `avx2`, `avx512`.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Portable => "portable",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// Whether this CPU has every feature the level's kernels enable.
    pub fn supported(self) -> bool {
        self <= detected()
    }
}

impl fmt::Display for Isa {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not an [`Isa`] level.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnknownIsa(pub String);

impl fmt::Display for UnknownIsa {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown instruction-set level {:?} (expected portable, avx2 or avx512)",
            self.0
        )
    }
}

impl std::error::Error for UnknownIsa {}

impl FromStr for Isa {
    type Err = UnknownIsa;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "portable" | "scalar" | "generic" => Ok(Isa::Portable),
            "avx2" | "avx2fma" | "avx2+fma" => Ok(Isa::Avx2),
            "avx512" | "avx-512" => Ok(Isa::Avx512),
            _ => Err(UnknownIsa(s.to_string())),
        }
    }
}

/// Whether the portable level's code may use fused multiply-add (`f32::mul_add`): only where
/// the baseline target has it (aarch64, or an x86-64 build with `-C target-feature=+fma`);
/// elsewhere `mul_add` is a slow libm call and the portable kernels multiply, then add.
pub const PORTABLE_FMA: bool = cfg!(any(target_arch = "aarch64", target_feature = "fma"));

/// The CPU features the kernels care about, as detected at run time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Features {
    /// AVX2.
    pub avx2: bool,
    /// FMA3.
    pub fma: bool,
    /// BMI2.
    pub bmi2: bool,
    /// AVX-512 Foundation.
    pub avx512f: bool,
    /// AVX-512 vector-length extensions.
    pub avx512vl: bool,
    /// AVX-512 doubleword / quadword.
    pub avx512dq: bool,
    /// AVX-512 byte / word.
    pub avx512bw: bool,
    /// AVX-512 BF16 dot products.
    pub avx512bf16: bool,
}

impl Features {
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            Features {
                avx2: has!("avx2"),
                fma: has!("fma"),
                bmi2: has!("bmi2"),
                avx512f: has!("avx512f"),
                avx512vl: has!("avx512vl"),
                avx512dq: has!("avx512dq"),
                avx512bw: has!("avx512bw"),
                avx512bf16: has!("avx512bf16"),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            Features::default()
        }
    }

    /// The highest level these features run.
    pub fn level(&self) -> Isa {
        let avx2 = self.avx2 && self.fma;
        if avx2 && self.bmi2 && self.avx512f && self.avx512vl && self.avx512dq && self.avx512bw {
            Isa::Avx512
        } else if avx2 {
            Isa::Avx2
        } else {
            Isa::Portable
        }
    }
}

/// The features of this CPU (detected once).
pub fn features() -> &'static Features {
    static F: OnceLock<Features> = OnceLock::new();
    F.get_or_init(Features::detect)
}

/// The highest level this CPU runs (ignores `NDT_ISA`).
pub fn detected() -> Isa {
    features().level()
}

/// Every level this CPU runs, lowest first (what a cross-ISA test iterates over).
pub fn runnable() -> Vec<Isa> {
    Isa::ALL.into_iter().filter(|i| i.supported()).collect()
}

/// The level `NDT_ISA` asks for, if set: `Ok(None)` when unset or empty.
pub fn requested() -> Result<Option<Isa>, UnknownIsa> {
    match std::env::var("NDT_ISA") {
        Ok(s) if !s.trim().is_empty() => s.parse().map(Some),
        _ => Ok(None),
    }
}

/// The level every kernel runs in this process: the detected level, lowered by `NDT_ISA`.
/// An unknown name, or a level above the CPU's, prints one warning and is ignored.
pub fn isa() -> Isa {
    static I: OnceLock<Isa> = OnceLock::new();
    *I.get_or_init(|| {
        let (level, warning) = resolve(detected(), requested());
        if let Some(w) = warning {
            eprintln!("warning: {w}");
        }
        level
    })
}

/// The level used for a detected level and an `NDT_ISA` request, and the warning to print
/// when the request is ignored.
fn resolve(det: Isa, req: Result<Option<Isa>, UnknownIsa>) -> (Isa, Option<String>) {
    match req {
        Ok(None) => (det, None),
        Ok(Some(r)) if r <= det => (r, None),
        Ok(Some(r)) => (
            det,
            Some(format!(
                "NDT_ISA={r}, but this CPU only runs up to {det}; using {det}"
            )),
        ),
        Err(e) => (det, Some(format!("NDT_ISA: {e}; using {det}"))),
    }
}

/// [`isa`] capped at `max` (a kernel family that has no implementation above `max`).
pub fn isa_at_most(max: Isa) -> Isa {
    isa().min(max)
}

/// For test suites: an error when `NDT_ISA` is malformed or names a level this CPU lacks, so
/// a run that was asked to exercise a path fails instead of silently running a lower one.
pub fn require_env() -> Result<Isa, String> {
    match requested() {
        Ok(None) => Ok(isa()),
        Ok(Some(r)) if r.supported() => Ok(r),
        Ok(Some(r)) => Err(format!(
            "NDT_ISA={r} was asked for, but this CPU only runs up to {} (features: {:?})",
            detected(),
            features()
        )),
        Err(e) => Err(format!("NDT_ISA: {e}")),
    }
}

/// One line naming the CPU model (Linux `/proc/cpuinfo`), the detected level and the level in
/// use, for benchmark and test reports.
pub fn describe() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    format!("{model}; detected {}, running {}", detected(), isa())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_levels_are_ordered() {
        for i in Isa::ALL {
            assert_eq!(i.name().parse::<Isa>(), Ok(i));
        }
        assert!(Isa::Portable < Isa::Avx2 && Isa::Avx2 < Isa::Avx512);
        assert!("sse9".parse::<Isa>().is_err());
        assert_eq!(" AVX2 ".parse::<Isa>(), Ok(Isa::Avx2));
    }

    #[test]
    fn level_needs_every_feature() {
        let all = Features {
            avx2: true,
            fma: true,
            bmi2: true,
            avx512f: true,
            avx512vl: true,
            avx512dq: true,
            avx512bw: true,
            avx512bf16: false,
        };
        assert_eq!(all.level(), Isa::Avx512);
        assert_eq!(
            Features {
                avx512bw: false,
                ..all
            }
            .level(),
            Isa::Avx2
        );
        assert_eq!(Features { fma: false, ..all }.level(), Isa::Portable);
        assert_eq!(Features::default().level(), Isa::Portable);
    }

    #[test]
    fn a_request_lowers_the_level_and_never_raises_it() {
        use Isa::*;
        assert_eq!(resolve(Avx512, Ok(None)), (Avx512, None));
        assert_eq!(resolve(Avx512, Ok(Some(Avx2))), (Avx2, None));
        assert_eq!(resolve(Avx2, Ok(Some(Portable))), (Portable, None));
        let (level, warning) = resolve(Avx2, Ok(Some(Avx512)));
        assert_eq!(level, Avx2);
        assert!(warning.is_some_and(|w| w.contains("only runs up to avx2")));
        let (level, warning) = resolve(Portable, Err(UnknownIsa("sse9".into())));
        assert_eq!(level, Portable);
        assert!(warning.is_some_and(|w| w.contains("sse9")));
    }

    #[test]
    fn runnable_levels_are_at_or_below_detected() {
        let r = runnable();
        assert_eq!(r.first(), Some(&Isa::Portable));
        assert_eq!(r.last(), Some(&detected()));
        assert!(isa() <= detected());
        eprintln!("ndt-cpu: {}", describe());
    }
}
