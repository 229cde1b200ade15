//! The intake side (take a sample off a topic, count it, offer it to the
//! writer's queue) allocates nothing once warm: it shares its CPU with
//! realtime services and must stay cheap.
use iceoryx2::prelude::*;
use tandem_contract::sample::JointState;
use tandem_contract::sample::tests_support::zero_joint_state;
use tandem_contract::topic;
use tandem_ipc::{Ipc, remove_shm_files};
use tandem_record::pipeline::Sample;
use tandem_recorder::Intake;
use tandem_rt::pool::{PoolAllocator, count_system_allocations as count_allocations};

#[global_allocator]
static A: PoolAllocator = PoolAllocator;

#[test]
fn the_intake_allocates_nothing_after_warm_up() {
    let prefix = format!("tdm_rec_alloc_{}_", std::process::id());
    let mut c = Config::default();
    c.global.prefix = FileName::new(prefix.as_bytes()).unwrap();
    let ipc = Ipc::with_config("recorder-alloc", &c).unwrap();
    let sub = ipc.subscriber::<JointState>(&topic::JOINT_STATE).unwrap();
    let publ = ipc.publisher::<JointState>(&topic::JOINT_STATE).unwrap();
    let (tx, rx) = std::sync::mpsc::sync_channel(64);
    let mut intake = Intake::new(tx);
    let mut total = 0;
    for round in 0..50u64 {
        for k in 0..3 {
            let mut s = zero_joint_state();
            s.header.cycle = round * 3 + k;
            publ.publish(s).unwrap();
        }
        let (n, calls) = count_allocations(|| {
            let mut n = 0;
            while let Some(x) = sub.next() {
                intake.offer(Sample::State(x), round);
                n += 1;
            }
            n
        });
        total += n;
        // The writer's side, not counted: it may allocate.
        while rx.try_recv().is_ok() {}
        if round >= 5 {
            assert_eq!(calls, 0, "round {round}: {calls} system allocations");
        }
    }
    assert_eq!(intake.counts[0].received, total as u64);
    assert_eq!(intake.counts[0].dropped, 0);
    drop((sub, publ, ipc));
    remove_shm_files(&prefix);
}
