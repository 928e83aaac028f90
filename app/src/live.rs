//! Live MVN input of the workbench: a [`ReceiverThread`] bound to the address the source
//! panel names (`mvn://HOST:PORT[?from=SENDER]`, default `0.0.0.0:9763`, pinned to the
//! named sender or the first heard), the packet statistics the
//! panel shows, the sample rate measured over the last second, and the latest frame for the
//! human view. The control loop reads the same receiver's mailbox through its own
//! [`MvnSource`] (each reader keeps its own sequence number, so neither consumes the
//! other's samples).
//!
//! Conventions: frames as the core delivers them (metres, world Z up, MVN segments);
//! times from the local monotonic clock.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use mimic_core::mocap::mvn_stream::{
    LatestSample, ReceiverConfig, ReceiverThread, StreamSample, StreamStats,
};
use mimic_core::mocap::skeleton::HumanFrame;
use mimic_core::net::PeerPolicy;
use mimic_core::runtime::MvnSource;
use thiserror::Error;

/// Default address the source panel offers.
pub const DEFAULT_URL: &str = "mvn://0.0.0.0:9763";

/// Errors of starting a live stream.
#[derive(Debug, Error)]
pub enum LiveError {
    #[error("live source {url:?}: {message}")]
    Start { url: String, message: String },
}

/// A live MVN stream the workbench listens to.
#[derive(Debug)]
pub struct LiveStream {
    /// The URL it was started from.
    pub url: String,
    /// The bound local address (the real port when the URL asked for port 0).
    pub addr: SocketAddr,
    /// Which sender the stream admits (`?from=` of the URL, else the first heard).
    pub policy: PeerPolicy,
    thread: Option<ReceiverThread>,
    seen_seq: u64,
    sample: StreamSample,
    have_sample: bool,
    /// Counters as last read.
    pub stats: StreamStats,
    /// Performer name from the stream's meta data (type 12), once received.
    pub character: Option<String>,
    /// When the latest sample arrived (local clock).
    pub last_sample_at: Option<Instant>,
    /// (read time, complete samples so far), for the rate over the last second.
    window: VecDeque<(Instant, u64)>,
    /// The frames of the last [`HISTORY_S`], every one the receiver took: what *learn this
    /// walk* learns from.
    recorder: Option<Recorder>,
}

/// (arrival time, frame) of the stream's recent samples.
type History = Arc<Mutex<VecDeque<(Instant, HumanFrame)>>>;

/// A thread that keeps every sample of the last [`HISTORY_S`] from the receiver's mailbox
/// (it checks the mailbox every millisecond, so a 240 Hz stream is kept whole).
#[derive(Debug)]
struct Recorder {
    history: History,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Recorder {
    fn spawn(mailbox: Arc<LatestSample>) -> std::io::Result<Recorder> {
        let history: History = Arc::new(Mutex::new(VecDeque::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (h, halt) = (Arc::clone(&history), Arc::clone(&stop));
        let thread = std::thread::Builder::new()
            .name("mvn-recorder".into())
            .spawn(move || {
                let mut seen = 0;
                let mut sample = StreamSample::empty(Instant::now());
                while !halt.load(Ordering::Relaxed) {
                    if let Some(seq) = mailbox.read_newer(seen, &mut sample) {
                        seen = seq;
                        let at = sample.received_at;
                        let mut g = h.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                        g.push_back((at, sample.frame.clone()));
                        while g
                            .front()
                            .is_some_and(|(t, _)| at.duration_since(*t).as_secs_f64() > HISTORY_S)
                        {
                            g.pop_front();
                        }
                    }
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
            })?;
        Ok(Recorder {
            history,
            stop,
            thread: Some(thread),
        })
    }

    fn stop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.stop();
    }
}

/// How much of the stream the workbench keeps for *learn this walk* (s).
pub const HISTORY_S: f64 = mimic_core::primitives::LEARN_THIS_WALK_S;

impl LiveStream {
    /// Binds and starts the receiver thread.
    pub fn start(url: &str) -> Result<LiveStream, LiveError> {
        let err = |message: String| LiveError::Start {
            url: url.to_owned(),
            message,
        };
        let config = ReceiverConfig::from_url(url.trim()).map_err(|e| err(e.to_string()))?;
        let thread = ReceiverThread::spawn(&config).map_err(|e| err(e.to_string()))?;
        let recorder =
            Recorder::spawn(Arc::clone(thread.mailbox())).map_err(|e| err(e.to_string()))?;
        Ok(LiveStream {
            url: url.trim().to_owned(),
            addr: thread.local_addr(),
            policy: config.peer,
            thread: Some(thread),
            seen_seq: 0,
            sample: StreamSample::empty(Instant::now()),
            have_sample: false,
            stats: StreamStats::default(),
            character: None,
            last_sample_at: None,
            window: VecDeque::with_capacity(128),
            recorder: Some(recorder),
        })
    }

    /// The receiver's mailbox (shared with the control loop).
    pub fn mailbox(&self) -> Option<Arc<LatestSample>> {
        self.thread.as_ref().map(|t| Arc::clone(t.mailbox()))
    }

    /// A control-loop input reading this stream.
    pub fn loop_source(&self) -> Option<MvnSource> {
        self.mailbox().map(MvnSource::new)
    }

    /// Reads the counters and the newest sample; true when a newer frame arrived since the
    /// last call. Call once per UI frame.
    pub fn poll(&mut self, now: Instant) -> bool {
        let Some(mailbox) = self.thread.as_ref().map(ReceiverThread::mailbox) else {
            return false;
        };
        self.stats = mailbox.stats();
        let newer = match mailbox.read_newer(self.seen_seq, &mut self.sample) {
            Some(seq) => {
                self.seen_seq = seq;
                self.have_sample = true;
                self.last_sample_at = Some(self.sample.received_at);
                true
            }
            None => false,
        };
        if self.character.is_none() {
            if let Some(x) = mailbox.extras().filter(|x| !x.name.is_empty()) {
                self.character = Some(x.name);
            }
        }
        self.window.push_back((now, self.stats.samples_complete));
        while self
            .window
            .front()
            .is_some_and(|(t, _)| now.duration_since(*t).as_secs_f64() > 1.0)
        {
            self.window.pop_front();
        }
        newer
    }

    /// How long the recorded stretch is (s); `None` before two samples.
    pub fn recent_span_s(&self) -> Option<f64> {
        let history = self.recorder.as_ref()?.history.lock().ok()?;
        let (first, _) = history.front()?;
        let (last, _) = history.back()?;
        let span_s = last.duration_since(*first).as_secs_f64();
        (history.len() >= 2 && span_s > 0.0).then_some(span_s)
    }

    /// The stream's last [`HISTORY_S`] (at most) as a clip: every sample the receiver took,
    /// at their mean arrival rate (times from 0, uniformly spaced). `None` before two samples.
    pub fn recent_clip(&self) -> Option<mimic_core::mocap::skeleton::HumanClip> {
        use mimic_core::mocap::skeleton::{ClipMeta, HumanClip};
        let history = self.recorder.as_ref()?.history.lock().ok()?;
        let (first, _) = history.front()?;
        let (last, _) = history.back()?;
        let n = history.len();
        let span_s = last.duration_since(*first).as_secs_f64();
        if n < 2 || span_s <= 0.0 {
            return None;
        }
        let rate_hz = (n - 1) as f64 / span_s;
        let frames = history
            .iter()
            .enumerate()
            .map(|(k, (_, f))| {
                let mut f = f.clone();
                f.t_s = k as f64 / rate_hz;
                f
            })
            .collect();
        Some(HumanClip {
            meta: ClipMeta::in_metres(
                "mvn-stream",
                &self.url,
                self.character.as_deref().unwrap_or(""),
            ),
            rate_hz,
            frames,
            contacts: None,
        })
    }

    /// The latest frame, once one arrived.
    pub fn frame(&self) -> Option<&HumanFrame> {
        self.have_sample.then_some(&self.sample.frame)
    }

    /// The latest sample (counter, time code, datagrams), once one arrived.
    pub fn sample(&self) -> Option<&StreamSample> {
        self.have_sample.then_some(&self.sample)
    }

    /// Complete samples per second over the last second of polls (0 before two polls).
    pub fn rate_hz(&self) -> f64 {
        match (self.window.front(), self.window.back()) {
            (Some((t0, n0)), Some((t1, n1))) if t1 > t0 => {
                n1.saturating_sub(*n0) as f64 / t1.duration_since(*t0).as_secs_f64()
            }
            _ => 0.0,
        }
    }

    /// Seconds since the latest sample arrived.
    pub fn age_s(&self, now: Instant) -> Option<f64> {
        self.last_sample_at
            .map(|t| now.saturating_duration_since(t).as_secs_f64())
    }

    /// Stops the receiver thread; the final counters.
    pub fn stop(&mut self) -> StreamStats {
        // The recorded stretch stays: a walk can be learned after the stream ended.
        if let Some(r) = self.recorder.as_mut() {
            r.stop();
        }
        if let Some(t) = self.thread.take() {
            if let Ok(s) = t.stop() {
                self.stats = s;
            }
        }
        self.stats
    }

    /// Whether the receiver thread runs.
    pub fn is_running(&self) -> bool {
        self.thread.is_some()
    }
}

impl Drop for LiveStream {
    fn drop(&mut self) {
        self.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_urls_are_typed_errors() {
        for url in [
            "udp://1.2.3.4:9763",
            "mvn://host.example:9763",
            "mvn://:99999",
        ] {
            let e = LiveStream::start(url).unwrap_err();
            assert!(e.to_string().contains(url), "{e}");
        }
    }

    #[test]
    fn rate_is_zero_before_samples() {
        let mut s = LiveStream::start("mvn://127.0.0.1:0").unwrap();
        assert_ne!(s.addr.port(), 0);
        assert!(!s.poll(Instant::now()));
        assert_eq!(s.rate_hz(), 0.0);
        assert!(s.frame().is_none());
        s.stop();
        assert!(!s.is_running());
    }
}
