//! The training observer of a run: a progress bar per epoch (loss, steps/s, ETA) and one line
//! per epoch on stderr.

use indicatif::{ProgressBar, ProgressStyle};
use ndt_net::train::{EpochRecord, StepRecord, TrainConfig, TrainObserver, TrainState};

/// Progress bar per epoch (loss, steps/s, ETA) and one line per epoch.
#[derive(Default)]
pub(crate) struct Progress {
    bar: Option<ProgressBar>,
}

impl Progress {
    /// Clears the bar of the last epoch.
    pub(crate) fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }

    fn println(&self, text: &str) {
        match &self.bar {
            Some(bar) => bar.println(text),
            None => eprintln!("{text}"),
        }
    }
}

impl TrainObserver for Progress {
    fn run_start(&mut self, state: &TrainState, config: &TrainConfig) {
        self.println(&format!(
            "run: epochs {}, starting at epoch {} step {} (global step {}), {} clouds per step",
            config.epochs,
            state.epoch,
            state.step,
            state.global_step,
            config.batch.clouds_per_step()
        ));
    }

    fn epoch_start(&mut self, epoch: usize, steps: usize, first_step: usize) {
        self.finish();
        let bar = ProgressBar::new(steps as u64);
        if let Ok(style) = ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} {msg} {per_sec} ETA {eta}",
        ) {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_prefix(format!("epoch {epoch}"));
        bar.set_position(first_step as u64);
        bar.reset_eta();
        self.bar = Some(bar);
    }

    fn step(&mut self, r: &StepRecord) {
        if let Some(bar) = &self.bar {
            bar.set_message(format!("loss {:.4} lr {:.1e}", r.loss, r.lr));
            bar.set_position((r.step + 1) as u64);
        }
    }

    fn epoch_end(&mut self, r: &EpochRecord) {
        let recall = match (r.recall_at_1, r.recall_at_1_percent) {
            (Some(a), Some(b)) => format!(", AR@1 {a:.2}% AR@1% {b:.2}% ({:.0} s)", r.validation_s),
            _ => String::new(),
        };
        self.println(&format!(
            "epoch {}: mean loss {:.4}, {} steps, lr {:.1e}, skipped queries {} (few positives) {} (few negatives){recall}, {:.0} s total",
            r.epoch,
            r.mean_loss,
            r.steps,
            r.lr,
            r.skipped_few_positives,
            r.skipped_few_negatives,
            r.elapsed_s
        ));
    }

    fn message(&mut self, text: &str) {
        if !text.starts_with("checkpoint:") {
            self.println(text);
        }
    }
}
