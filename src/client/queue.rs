//! The job's work queue: scans waiting to be sent, including those waiting out a retry backoff.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::Notify;

use super::ScanJob;

/// A scan and how many times it has been tried.
#[derive(Debug, Clone)]
pub struct Pending {
    pub job: Arc<ScanJob>,
    pub attempts: u32,
}

/// What [`WorkQueue::try_take`] found.
#[derive(Debug)]
pub enum Take {
    Job(Pending),
    /// Nothing ready now, but scans are still in flight or backing off.
    Wait,
    /// Every scan is finished, or the job was aborted.
    Done,
}

#[derive(Debug)]
struct State {
    ready: VecDeque<Pending>,
    /// Scans not yet finished for good (ready, in flight, or backing off).
    outstanding: usize,
    aborted: bool,
}

/// Shared by every stream: each scan is owned by exactly one place at a time (the queue, one
/// stream's in-flight window, or a backoff timer), so it is answered at most once.
#[derive(Debug)]
pub struct WorkQueue {
    state: Mutex<State>,
    changed: Notify,
}

impl WorkQueue {
    pub fn new(jobs: Vec<ScanJob>) -> Arc<Self> {
        let ready: VecDeque<Pending> = jobs
            .into_iter()
            .map(|j| Pending {
                job: Arc::new(j),
                attempts: 0,
            })
            .collect();
        Arc::new(Self {
            state: Mutex::new(State {
                outstanding: ready.len(),
                ready,
                aborted: false,
            }),
            changed: Notify::new(),
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn try_take(&self) -> Take {
        let mut s = self.lock();
        if s.aborted || s.outstanding == 0 {
            return Take::Done;
        }
        match s.ready.pop_front() {
            Some(p) => Take::Job(p),
            None => Take::Wait,
        }
    }

    /// The next ready scan, waiting for one while others are in flight; None once all are done.
    pub async fn take(&self) -> Option<Pending> {
        loop {
            let changed = self.changed.notified();
            tokio::pin!(changed);
            // Registered before looking, so a push between the look and the wait is not missed.
            changed.as_mut().enable();
            match self.try_take() {
                Take::Job(p) => return Some(p),
                Take::Done => return None,
                Take::Wait => changed.await,
            }
        }
    }

    /// A scan is finished for good (answered, or failed past its retries).
    pub fn finish(&self) {
        let mut s = self.lock();
        s.outstanding = s.outstanding.saturating_sub(1);
        drop(s);
        self.changed.notify_waiters();
    }

    /// Puts a scan back after `delay`.
    pub fn requeue(self: &Arc<Self>, pending: Pending, delay: Duration) {
        let queue = Arc::clone(self);
        tokio::spawn(async move {
            tokio::time::sleep(delay).await;
            queue.lock().ready.push_back(pending);
            queue.changed.notify_waiters();
        });
    }

    /// Stops handing out scans; those not finished count as failed.
    pub fn abort(&self) {
        self.lock().aborted = true;
        self.changed.notify_waiters();
    }

    pub fn outstanding(&self) -> usize {
        self.lock().outstanding
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jobs(n: usize) -> Vec<ScanJob> {
        (0..n)
            .map(|k| ScanJob {
                name: k.to_string(),
                path: format!("{k}.bin").into(),
            })
            .collect()
    }

    #[tokio::test]
    async fn a_requeued_scan_comes_back_and_the_queue_ends_when_all_finish() {
        let q = WorkQueue::new(jobs(2));
        let a = q.take().await.unwrap();
        let b = q.take().await.unwrap();
        assert!(matches!(q.try_take(), Take::Wait));
        q.finish();
        q.requeue(a, Duration::from_millis(20));
        // Waits for the backoff rather than reporting the end.
        let again = tokio::time::timeout(Duration::from_secs(2), q.take())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(again.job.name, "0");
        drop(b);
        q.finish();
        assert!(q.take().await.is_none());
        assert_eq!(q.outstanding(), 0);
    }

    #[tokio::test]
    async fn abort_wakes_waiters() {
        let q = WorkQueue::new(jobs(1));
        let _held = q.take().await.unwrap();
        let waiter = tokio::spawn({
            let q = Arc::clone(&q);
            async move { q.take().await.is_none() }
        });
        tokio::time::sleep(Duration::from_millis(20)).await;
        q.abort();
        assert!(waiter.await.unwrap());
    }
}
