//! A subscriber that stops reading (a stalled recorder) cannot block or
//! fail a publisher of the topics' QoS: iceoryx2's safe overflow overwrites
//! the subscriber's oldest sample, and the wake-up event does not back up.
use iceoryx2::prelude::*;
use tandem_contract::sample::JointState;
use tandem_contract::sample::tests_support::zero_joint_state;
use tandem_contract::topic;
use tandem_ipc::{Ipc, remove_shm_files};

#[test]
fn a_subscriber_that_never_reads_neither_blocks_nor_fails_the_publisher() {
    let prefix = format!("tdm_rec_qos_{}_", std::process::id());
    let mut c = Config::default();
    c.global.prefix = FileName::new(prefix.as_bytes()).unwrap();
    let ipc = Ipc::with_config("recorder-qos", &c).unwrap();
    let stalled = ipc.subscriber::<JointState>(&topic::JOINT_STATE).unwrap();
    let publ = ipc.publisher::<JointState>(&topic::JOINT_STATE).unwrap();
    // Far more samples than the subscriber's queue, and than iceoryx2's
    // sample pool: every publish (loan, send, notify) still succeeds.
    let n = 100 * topic::JOINT_STATE.buffer as u64;
    for cycle in 0..n {
        let mut s = zero_joint_state();
        s.header.cycle = cycle;
        publ.publish(s)
            .unwrap_or_else(|e| panic!("publish {cycle} failed: {e}"));
    }
    // The stalled subscriber holds the newest `buffer` samples, in order.
    let mut got = Vec::new();
    while let Some(s) = stalled.next() {
        got.push(s.header.cycle);
    }
    let want: Vec<u64> = (n - topic::JOINT_STATE.buffer as u64..n).collect();
    assert_eq!(got, want);
    drop((stalled, publ, ipc));
    remove_shm_files(&prefix);
}
