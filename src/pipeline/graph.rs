use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use crossbeam_channel::{Receiver, Sender, bounded};

/// What travels between stages.
#[derive(Debug)]
pub enum Packet<T> {
    /// One item of data.
    Msg(T),
    /// Upstream asks every stage to emit what it holds (e.g. end of a pass).
    Flush,
    /// End of stream: the producer finished normally.
    Done,
    /// The producer (or a stage above it) failed; the graph stops with this reason.
    Failed(Arc<anyhow::Error>),
}

/// The downstream side a stage writes into. Sending blocks while the channel
/// is full (back-pressure); the time blocked is counted for `--stats`.
pub struct Emitter<T> {
    tx: Sender<Packet<T>>,
    blocked: Duration,
    sent: u64,
}

/// Returned by `emit` when downstream has gone away: the stage should stop.
#[derive(Debug, thiserror::Error)]
#[error("downstream stage stopped")]
pub struct DownstreamGone;

impl<T> Emitter<T> {
    /// Sends one item; `Err(DownstreamGone)` when the consumer has stopped.
    pub fn emit(&mut self, item: T) -> Result<(), DownstreamGone> {
        self.send(Packet::Msg(item))?;
        self.sent += 1;
        Ok(())
    }

    fn send(&mut self, p: Packet<T>) -> Result<(), DownstreamGone> {
        let p = match self.tx.try_send(p) {
            Ok(()) => return Ok(()),
            Err(crossbeam_channel::TrySendError::Disconnected(_)) => return Err(DownstreamGone),
            Err(crossbeam_channel::TrySendError::Full(p)) => p,
        };
        let t0 = Instant::now();
        let r = self.tx.send(p).map_err(|_| DownstreamGone);
        self.blocked += t0.elapsed();
        r
    }
}

/// Produces the stream: called until it returns `Ok(false)`.
pub trait Source: Send + 'static {
    type Out: Send + 'static;
    /// Emits zero or more items; `Ok(false)` at end of stream.
    fn produce(&mut self, out: &mut Emitter<Self::Out>) -> Result<bool>;
}

/// Turns each input into zero or more outputs.
pub trait Stage: Send + 'static {
    type In: Send + 'static;
    type Out: Send + 'static;
    fn process(&mut self, input: Self::In, out: &mut Emitter<Self::Out>) -> Result<()>;
    /// Called on `Packet::Flush`, before the flush is forwarded.
    fn flush(&mut self, _out: &mut Emitter<Self::Out>) -> Result<()> {
        Ok(())
    }
    /// Called once at end of stream, before `Done` is forwarded.
    fn finish(&mut self, _out: &mut Emitter<Self::Out>) -> Result<()> {
        Ok(())
    }
}

/// Consumes the stream on the caller's thread and returns a result.
pub trait Sink {
    type In: Send + 'static;
    type Output;
    fn consume(&mut self, input: Self::In) -> Result<()>;
    fn flush(&mut self) -> Result<()> {
        Ok(())
    }
    fn finish(self) -> Result<Self::Output>;
}

/// Per-stage counters for `--stats`: time spent working and time blocked on a
/// full output channel (back-pressure from the stage below).
#[derive(Clone, Debug, Default)]
pub struct StageStats {
    pub name: String,
    pub items_out: u64,
    pub busy: Duration,
    pub blocked_on_send: Duration,
}

/// A linear graph under construction; `finish` runs the sink and joins all threads.
pub struct Graph {
    capacity: usize,
    threads: Vec<(String, JoinHandle<()>)>,
    stats: Arc<Mutex<Vec<StageStats>>>,
}

/// The receiving end of a stage's output, to be wired into the next stage.
pub struct Port<T> {
    rx: Receiver<Packet<T>>,
}

fn failed<T>(name: &str, e: anyhow::Error) -> Packet<T> {
    Packet::Failed(Arc::new(e.context(format!("stage `{name}`"))))
}

impl Graph {
    /// `capacity` is the bound of every channel, in packets (at least 1).
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            threads: Vec::new(),
            stats: Arc::default(),
        }
    }

    fn spawn(&mut self, name: &str, f: impl FnOnce() -> StageStats + Send + 'static) {
        let stats = Arc::clone(&self.stats);
        let handle = std::thread::Builder::new()
            .name(format!("pignav-{name}"))
            .spawn(move || {
                let s = f();
                if let Ok(mut v) = stats.lock() {
                    v.push(s);
                }
            })
            .expect("spawning a thread only fails when the OS is out of resources");
        self.threads.push((name.to_string(), handle));
    }

    /// Adds the source stage.
    pub fn source<S: Source>(&mut self, name: &str, mut src: S) -> Port<S::Out> {
        let (tx, rx) = bounded(self.capacity);
        let name_owned = name.to_string();
        self.spawn(name, move || {
            let mut out = Emitter {
                tx,
                blocked: Duration::ZERO,
                sent: 0,
            };
            let t0 = Instant::now();
            loop {
                match src.produce(&mut out) {
                    Ok(true) => continue,
                    Ok(false) => {
                        let _ = out.send(Packet::Done);
                        break;
                    }
                    Err(e) => {
                        if !e.is::<DownstreamGone>() {
                            let _ = out.send(failed(&name_owned, e));
                        }
                        break;
                    }
                }
            }
            StageStats {
                name: name_owned,
                items_out: out.sent,
                busy: t0.elapsed().saturating_sub(out.blocked),
                blocked_on_send: out.blocked,
            }
        });
        Port { rx }
    }

    /// Adds a processing stage reading `input`.
    pub fn stage<S: Stage>(&mut self, name: &str, input: Port<S::In>, mut st: S) -> Port<S::Out> {
        let (tx, rx) = bounded(self.capacity);
        let name_owned = name.to_string();
        self.spawn(name, move || {
            let mut out = Emitter {
                tx,
                blocked: Duration::ZERO,
                sent: 0,
            };
            let mut busy = Duration::ZERO;
            let mut ended = false;
            for packet in input.rx.iter() {
                let t0 = Instant::now();
                let blocked0 = out.blocked;
                let r = match packet {
                    Packet::Msg(m) => st.process(m, &mut out),
                    Packet::Flush => st
                        .flush(&mut out)
                        .and_then(|_| out.send(Packet::Flush).map_err(Into::into)),
                    Packet::Done => {
                        ended = true;
                        st.finish(&mut out)
                            .and_then(|_| out.send(Packet::Done).map_err(Into::into))
                    }
                    Packet::Failed(e) => {
                        ended = true;
                        let _ = out.send(Packet::Failed(e));
                        Ok(())
                    }
                };
                busy += t0.elapsed().saturating_sub(out.blocked - blocked0);
                if let Err(e) = r {
                    if !e.is::<DownstreamGone>() {
                        let _ = out.send(failed(&name_owned, e));
                    }
                    break;
                }
                if ended {
                    break;
                }
            }
            if !ended {
                // Upstream vanished without Done or Failed: only a panic does that.
                let _ = out.send(failed(
                    &name_owned,
                    anyhow!("input ended without end-of-stream (upstream stage crashed)"),
                ));
            }
            StageStats {
                name: name_owned,
                items_out: out.sent,
                busy,
                blocked_on_send: out.blocked,
            }
        });
        Port { rx }
    }

    /// Runs `sink` on this thread until end of stream, joins every stage and
    /// returns the sink's output, or the first error that stopped the graph.
    pub fn finish<K: Sink>(
        self,
        name: &str,
        input: Port<K::In>,
        mut sink: K,
    ) -> Result<(K::Output, Vec<StageStats>)> {
        let t0 = Instant::now();
        let mut outcome: Result<()> = Err(anyhow!(
            "stage `{name}`: input ended without end-of-stream (upstream stage crashed)"
        ));
        for packet in input.rx.iter() {
            match packet {
                Packet::Msg(m) => {
                    if let Err(e) = sink.consume(m) {
                        outcome = Err(e.context(format!("stage `{name}`")));
                        break;
                    }
                }
                Packet::Flush => {
                    if let Err(e) = sink.flush() {
                        outcome = Err(e.context(format!("stage `{name}`")));
                        break;
                    }
                }
                Packet::Done => {
                    outcome = Ok(());
                    break;
                }
                Packet::Failed(e) => {
                    outcome = Err(anyhow!("{e:#}"));
                    break;
                }
            }
        }
        // Dropping the receiver unblocks any stage still sending, so joins finish.
        drop(input);
        let busy = t0.elapsed();
        let mut panicked = None;
        for (stage, h) in self.threads {
            if let Err(p) = h.join() {
                let msg = p
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| p.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                panicked.get_or_insert(anyhow!("stage `{stage}` panicked: {msg}"));
            }
        }
        if let Some(e) = panicked {
            return Err(e);
        }
        outcome?;
        let output = sink
            .finish()
            .map_err(|e| e.context(format!("stage `{name}`")))?;
        let mut stats = self.stats.lock().map(|v| v.clone()).unwrap_or_default();
        stats.push(StageStats {
            name: name.to_string(),
            items_out: 0,
            busy,
            blocked_on_send: Duration::ZERO,
        });
        Ok((output, stats))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Count {
        n: u64,
        upto: u64,
    }
    impl Source for Count {
        type Out = u64;
        fn produce(&mut self, out: &mut Emitter<u64>) -> Result<bool> {
            if self.n == self.upto {
                return Ok(false);
            }
            out.emit(self.n)?;
            self.n += 1;
            Ok(true)
        }
    }

    struct Double;
    impl Stage for Double {
        type In = u64;
        type Out = u64;
        fn process(&mut self, x: u64, out: &mut Emitter<u64>) -> Result<()> {
            out.emit(2 * x)?;
            Ok(())
        }
    }

    /// Fails on a given input, as a stage that meets bad data does.
    struct FailAt(u64);
    impl Stage for FailAt {
        type In = u64;
        type Out = u64;
        fn process(&mut self, x: u64, out: &mut Emitter<u64>) -> Result<()> {
            anyhow::ensure!(x != self.0, "bad value {x}");
            out.emit(x)?;
            Ok(())
        }
    }

    /// Emits a running sum at every flush and once at the end.
    struct SumOnFlush(u64);
    impl Stage for SumOnFlush {
        type In = u64;
        type Out = u64;
        fn process(&mut self, x: u64, _out: &mut Emitter<u64>) -> Result<()> {
            self.0 += x;
            Ok(())
        }
        fn finish(&mut self, out: &mut Emitter<u64>) -> Result<()> {
            out.emit(self.0)?;
            Ok(())
        }
    }

    struct Collect(Vec<u64>);
    impl Sink for Collect {
        type In = u64;
        type Output = Vec<u64>;
        fn consume(&mut self, x: u64) -> Result<()> {
            self.0.push(x);
            Ok(())
        }
        fn finish(self) -> Result<Vec<u64>> {
            Ok(self.0)
        }
    }

    #[test]
    fn data_passes_in_order_through_bounded_channels() {
        for cap in [1, 3, 64] {
            let mut g = Graph::new(cap);
            let p = g.source("count", Count { n: 0, upto: 10_000 });
            let p = g.stage("double", p, Double);
            let (v, stats) = g.finish("collect", p, Collect(Vec::new())).unwrap();
            assert_eq!(v, (0..10_000).map(|x| 2 * x).collect::<Vec<_>>());
            assert_eq!(stats.len(), 3);
        }
    }

    #[test]
    fn end_of_stream_reaches_finish() {
        let mut g = Graph::new(4);
        let p = g.source("count", Count { n: 0, upto: 101 });
        let p = g.stage("sum", p, SumOnFlush(0));
        let (v, _) = g.finish("collect", p, Collect(Vec::new())).unwrap();
        assert_eq!(v, vec![5050]);
    }

    #[test]
    fn a_failing_stage_stops_the_graph_with_its_reason() {
        // The source could produce 10^9 items: the graph must stop soon after the
        // failure instead of draining it, so this test would hang if it did not.
        let mut g = Graph::new(2);
        let p = g.source(
            "count",
            Count {
                n: 0,
                upto: 1_000_000_000,
            },
        );
        let p = g.stage("check", p, FailAt(500));
        let p = g.stage("double", p, Double);
        let e = g.finish("collect", p, Collect(Vec::new())).unwrap_err();
        let msg = format!("{e:#}");
        assert!(
            msg.contains("stage `check`") && msg.contains("bad value 500"),
            "{msg}"
        );
    }

    #[test]
    fn a_failing_sink_stops_upstream() {
        struct FailingSink;
        impl Sink for FailingSink {
            type In = u64;
            type Output = ();
            fn consume(&mut self, x: u64) -> Result<()> {
                anyhow::ensure!(x < 10, "disk full at {x}");
                Ok(())
            }
            fn finish(self) -> Result<()> {
                Ok(())
            }
        }
        let mut g = Graph::new(2);
        let p = g.source(
            "count",
            Count {
                n: 0,
                upto: 1_000_000_000,
            },
        );
        let e = g.finish("write", p, FailingSink).unwrap_err();
        assert!(format!("{e:#}").contains("stage `write`: disk full at 10"));
    }

    #[test]
    fn a_panicking_stage_is_reported_not_propagated() {
        struct Boom;
        impl Stage for Boom {
            type In = u64;
            type Out = u64;
            fn process(&mut self, x: u64, _: &mut Emitter<u64>) -> Result<()> {
                if x == 3 {
                    panic!("boom at 3");
                }
                Ok(())
            }
        }
        let mut g = Graph::new(2);
        let p = g.source("count", Count { n: 0, upto: 100 });
        let p = g.stage("boom", p, Boom);
        let e = g.finish("collect", p, Collect(Vec::new())).unwrap_err();
        assert!(format!("{e:#}").contains("boom"), "{e:#}");
    }
}
