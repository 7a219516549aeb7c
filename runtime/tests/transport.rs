//! The socket and iceoryx2 transports carry samples in order, wake a waiting subscriber, count
//! what a full queue loses, and refuse datagrams of another type.

use protocol::Channel;
use protocol::{Header, PlantSample, StateEstimate};
use runtime::transport::{Iceoryx2, Publish, SocketKind, Sockets, Subscribe, Transport, Wake};
use std::time::{Duration, Instant};

fn domain(tag: &str) -> String {
    format!(
        "t{tag}{}x{}",
        std::process::id(),
        runtime::clock::monotonic_ns() % 1_000_000
    )
}

fn sample(k: u64) -> PlantSample {
    PlantSample {
        header: Header {
            sequence: k,
            cycle: k,
            t: k as f64 * 1e-3,
            ..Default::default()
        },
        position: [k as f64, -(k as f64), 0.5],
        ..Default::default()
    }
}

fn round_trip<X: Transport>(x: &X) {
    let rx: X::Rx<PlantSample> = x.subscriber(Channel::Truth, "estimator", true).unwrap();
    let polled: X::Rx<PlantSample> = x.subscriber(Channel::Truth, "logger", true).unwrap();
    let mut tx: X::Tx<PlantSample> = x.publisher(Channel::Truth).unwrap();
    assert!(rx.try_next().unwrap().is_none(), "nothing sent yet");
    for k in 0..10 {
        tx.send(&sample(k)).unwrap();
    }
    for k in 0..10 {
        assert_eq!(
            rx.try_next().unwrap(),
            Some(sample(k)),
            "in order, bit for bit"
        );
        assert_eq!(polled.try_next().unwrap(), Some(sample(k)));
    }
    assert!(rx.try_next().unwrap().is_none());
    // a wait with nothing sent times out
    let t0 = Instant::now();
    assert!(rx.wait(Duration::from_millis(20)).unwrap().is_none());
    assert!(t0.elapsed() >= Duration::from_millis(15));
    // a wait returns a sample sent since the last look at once, not at its timeout (the
    // cross-process wake-up itself is exercised by the pipeline tests)
    tx.send(&sample(42)).unwrap();
    let t0 = Instant::now();
    assert_eq!(rx.wait(Duration::from_secs(5)).unwrap(), Some(sample(42)));
    assert!(t0.elapsed() < Duration::from_secs(4));
    assert_eq!(polled.try_next().unwrap(), Some(sample(42)));
}

#[test]
fn unix_sockets_round_trip() {
    let d = domain("u");
    round_trip(&Sockets::new(SocketKind::Unix, &d, 0).unwrap());
    runtime::transport::cleanup(&d);
}

#[test]
fn udp_round_trip() {
    let d = domain("p");
    round_trip(&Sockets::new(SocketKind::Udp, &d, 0).unwrap());
    runtime::transport::cleanup(&d);
}

#[test]
fn iceoryx2_round_trip() {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let node = iceoryx2::prelude::NodeBuilder::new()
        .create::<iceoryx2::prelude::ipc::Service>()
        .unwrap();
    let node = std::rc::Rc::new(node);
    for wake in [Wake::Doorbell, Wake::Event] {
        let d = domain("i");
        round_trip(&Iceoryx2::new(node.clone(), &d, wake).unwrap());
        runtime::transport::cleanup(&d);
    }
}

#[test]
fn socket_refuses_another_type() {
    let d = domain("m");
    let x = Sockets::new(SocketKind::Unix, &d, 0).unwrap();
    // a publisher of another type on the plant channel's endpoint
    let rx: <Sockets as Transport>::Rx<PlantSample> =
        x.subscriber(Channel::Truth, "estimator", true).unwrap();
    let mut tx: <Sockets as Transport>::Tx<StateEstimate> = x.publisher(Channel::Truth).unwrap();
    tx.send(&StateEstimate::default()).unwrap();
    let e = rx.try_next().unwrap_err().to_string();
    assert!(e.contains("another sample type or protocol version"), "{e}");
    runtime::transport::cleanup(&d);
}

#[test]
fn full_socket_queue_is_counted_not_blocking() {
    let d = domain("f");
    let x = Sockets::new(SocketKind::Unix, &d, 0).unwrap();
    let _rx: <Sockets as Transport>::Rx<PlantSample> =
        x.subscriber(Channel::Truth, "estimator", true).unwrap();
    let mut tx: <Sockets as Transport>::Tx<PlantSample> = x.publisher(Channel::Truth).unwrap();
    let t0 = Instant::now();
    for k in 0..100_000 {
        tx.send(&sample(k)).unwrap();
    }
    // nobody reads: the queue fills, the rest is lost, and the publisher never blocked
    assert!(tx.lost() > 0);
    assert!(t0.elapsed() < Duration::from_secs(30));
    runtime::transport::cleanup(&d);
}
