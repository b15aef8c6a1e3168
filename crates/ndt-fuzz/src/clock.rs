//! The time an input costs: the process's CPU time during its read (`CLOCK_PROCESS_CPUTIME_ID`,
//! every thread of the process), which is what the time cap holds a reader to, and the wall
//! time beside it. Wall time alone made inputs "slow" whenever other work held the cores (a
//! reader descheduled for a second is not a slow reader); where the CPU clock is unavailable
//! (not Unix) the cap falls back to wall time.

use std::time::{Duration, Instant};

/// The CPU time this process has used so far, if the platform says.
fn process_cpu_time() -> Option<Duration> {
    #[cfg(unix)]
    {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `ts` is a valid, writable timespec; the call only writes it.
        let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
        if rc == 0 {
            return Some(Duration::new(
                u64::try_from(ts.tv_sec).ok()?,
                u32::try_from(ts.tv_nsec).ok()?,
            ));
        }
        None
    }
    #[cfg(not(unix))]
    {
        None
    }
}

/// A stopwatch of one input.
#[derive(Debug, Clone, Copy)]
pub(crate) struct InputClock {
    wall: Instant,
    cpu: Option<Duration>,
}

/// What one input cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct InputTime {
    /// The time the cap applies to: CPU time where measured, else wall time.
    pub(crate) capped: Duration,
    /// Wall time.
    pub(crate) wall: Duration,
    /// Whether `capped` is CPU time.
    pub(crate) cpu: bool,
}

impl InputClock {
    pub(crate) fn start() -> Self {
        InputClock {
            cpu: process_cpu_time(),
            wall: Instant::now(),
        }
    }

    pub(crate) fn stop(&self) -> InputTime {
        let wall = self.wall.elapsed();
        match (self.cpu, process_cpu_time()) {
            (Some(a), Some(b)) => InputTime {
                capped: b.saturating_sub(a),
                wall,
                cpu: true,
            },
            _ => InputTime {
                capped: wall,
                wall,
                cpu: false,
            },
        }
    }
}

impl InputTime {
    /// `1.178 s of CPU (wall 1.302 s) > 1s`.
    pub(crate) fn over(&self, cap: Duration) -> String {
        let what = if self.cpu { "of CPU" } else { "of wall time" };
        format!(
            "{:.3} s {what} (wall {:.3} s) > {cap:?}",
            self.capped.as_secs_f64(),
            self.wall.as_secs_f64()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_time_counts_work_not_sleep() {
        let clock = InputClock::start();
        std::thread::sleep(Duration::from_millis(200));
        let slept = clock.stop();
        assert!(slept.wall >= Duration::from_millis(200));
        if slept.cpu {
            assert!(slept.capped < Duration::from_millis(100), "{slept:?}");
        }
        let clock = InputClock::start();
        let mut x = 0u64;
        let t = Instant::now();
        while t.elapsed() < Duration::from_millis(200) {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
        let busy = clock.stop();
        // A busy loop's CPU time is most of its wall time (unless the machine starves it).
        assert!(busy.capped > Duration::ZERO, "{busy:?}");
        #[cfg(unix)]
        assert!(busy.cpu, "the CPU clock is available on Unix");
    }
}
