use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Bytes;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::TrainSettings;

/// What a checkpoint records beside the weights and the optimiser state: the steps, the time
/// and the run's settings (the FPN's [`TrainSettings`], or the descriptor's).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointState<S = TrainSettings> {
    /// Steps completed.
    pub step: u64,
    /// Training seconds so far, over all resumed runs.
    pub elapsed: f64,
    pub settings: S,
}

/// When a training run checkpoints (every `every`, and at its last step), and its training
/// seconds over all resumed sessions.
pub struct Cadence {
    every: Duration,
    /// Seconds of the sessions before this one.
    before: f64,
    session: Instant,
    last_save: Instant,
}

impl Cadence {
    pub fn new(every: Duration, before: f64) -> Self {
        let now = Instant::now();
        Self {
            every,
            before,
            session: now,
            last_save: now,
        }
    }

    /// Training seconds so far, this session's included.
    pub fn elapsed(&self) -> f64 {
        self.before + self.session.elapsed().as_secs_f64()
    }

    /// Whether step `done` of `steps` is checkpointed.
    pub fn due(&self, done: u64, steps: u64) -> bool {
        self.last_save.elapsed() >= self.every || done == steps
    }

    /// The state to save after step `done`; the interval restarts.
    pub fn state<S>(&mut self, done: u64, settings: S) -> CheckpointState<S> {
        self.last_save = Instant::now();
        CheckpointState {
            step: done,
            elapsed: self.elapsed(),
            settings,
        }
    }
}

/// `DIR/checkpoint/{model.bpk, optim.bpk, state.json}`, each replaced atomically; state.json is
/// written last, so a checkpoint is complete whenever its state file exists.
pub struct Checkpoint {
    dir: PathBuf,
}

impl Checkpoint {
    pub fn new(out: &Path) -> Self {
        Self {
            dir: out.join("checkpoint"),
        }
    }

    pub fn exists(&self) -> bool {
        self.dir.join("state.json").is_file()
    }

    pub fn save<M: Module + Clone, S: Serialize>(
        &self,
        module: &M,
        optim: &ModuleOptimizer,
        state: &CheckpointState<S>,
    ) -> anyhow::Result<()> {
        std::fs::create_dir_all(&self.dir)?;
        let model = module
            .clone()
            .into_record()
            .into_bytes()
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        write_atomic(&self.dir.join("model.bpk"), &model)?;
        let opt = optim.into_bytes().map_err(|e| anyhow::anyhow!("{e:?}"))?;
        write_atomic(&self.dir.join("optim.bpk"), &opt)?;
        write_atomic(
            &self.dir.join("state.json"),
            &serde_json::to_vec_pretty(state)?,
        )?;
        Ok(())
    }

    /// The module (`blank`, made for the saved state, then given the saved weights), the
    /// optimiser and the state.
    pub fn load<M: Module, S: DeserializeOwned>(
        &self,
        blank: impl FnOnce(&CheckpointState<S>) -> M,
        optim: ModuleOptimizer,
    ) -> anyhow::Result<(M, ModuleOptimizer, CheckpointState<S>)> {
        let state: CheckpointState<S> =
            serde_json::from_slice(&std::fs::read(self.dir.join("state.json"))?)
                .context("reading checkpoint state")?;
        let model = Bytes::from_bytes_vec(std::fs::read(self.dir.join("model.bpk"))?);
        let record =
            burn::store::ModuleRecord::from_bytes(model).map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let module = blank(&state)
            .try_load_record(record)
            .map_err(|e| anyhow::anyhow!("checkpoint weights: {e:?}"))?;
        let opt = Bytes::from_bytes_vec(std::fs::read(self.dir.join("optim.bpk"))?);
        let optim = optim
            .from_bytes(opt)
            .map_err(|e| anyhow::anyhow!("checkpoint optimiser: {e:?}"))?;
        Ok((module, optim, state))
    }
}

fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    crate::atomic_file::write_atomic(path, bytes)
        .with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cadence_is_due_at_the_last_step_and_after_its_interval_and_counts_earlier_sessions() {
        let never = Cadence::new(Duration::MAX, 5.0);
        assert!(!never.due(3, 10));
        assert!(never.due(10, 10));
        assert!(never.elapsed() >= 5.0 && never.elapsed() < 6.0);
        let mut always = Cadence::new(Duration::ZERO, 0.0);
        assert!(always.due(1, 10));
        let state = always.state(4, "settings");
        assert_eq!((state.step, state.settings), (4, "settings"));
        assert!(state.elapsed >= 0.0 && state.elapsed <= always.elapsed());
    }
}
