use std::io::Cursor;

use tandem_contract::sample::tests_support::zero_joint_state;

use super::*;

fn state(cycle: u64) -> Sample {
    let mut s = zero_joint_state();
    s.header.cycle = cycle;
    s.header.cycle_start_ns = 1_000_000 + cycle * 10_000_000;
    s.theta_rad[0] = cycle as f64 * 0.01;
    Sample::State(s)
}

#[test]
fn a_full_queue_drops_and_counts_without_blocking_and_gaps_count_as_missed() {
    let (tx, rx) = std::sync::mpsc::sync_channel(3);
    let mut intake = Intake::new(tx);
    // Cycles 0..=4 then 7: the queue takes 3, drops 3; 5 and 6 never came.
    for c in [0, 1, 2, 3, 4, 7] {
        intake.offer(state(c), 0);
    }
    // A publisher that restarts its count is not a loss.
    intake.offer(state(0), 0);
    let c = intake.counts[0];
    assert_eq!(c.received, 7);
    assert_eq!(c.dropped, 4);
    assert_eq!(c.missed, 2);
    assert_eq!(rx.try_iter().count(), 3);
}

#[test]
fn queued_samples_are_written_at_their_own_time_and_the_counts_go_into_metadata() {
    let (tx, rx) = std::sync::mpsc::sync_channel(16);
    let mut intake = Intake::new(tx);
    for c in 0..5 {
        intake.offer(state(c), 42);
    }
    let counts = intake.close();
    let w = McapWriter::new(Cursor::new(Vec::new()), PIPELINE_CHANNELS, &BTreeMap::new()).unwrap();
    let mut w = write_queued(rx, w, Duration::from_secs(1), || 0).unwrap();
    assert_eq!(w.written[0], 5);
    let meta = counts_metadata(&counts, &w.written.clone());
    w.write_metadata("recorder", &meta).unwrap();
    let bytes = w.finish().unwrap().into_inner();
    let d = tandem_record::read(&bytes).unwrap();
    let msgs = &d.topics["state"];
    assert_eq!(msgs.len(), 5);
    assert_eq!(msgs[3].0, 1_000_000 + 3 * 10_000_000);
    assert_eq!(msgs[3].1["theta_rad"]["RH"].as_f64(), Some(0.03));
    assert_eq!(msgs[3].1["cycle"].as_u64(), Some(3));
    assert_eq!(meta["state.received"], "5");
    assert_eq!(meta["state.dropped"], "0");
    assert_eq!(meta["state.written"], "5");
    assert!(counts_summary(&counts).starts_with("state 5 (dropped 0, missed 0)"));
}

#[test]
fn the_recorder_keeps_off_the_cpus_of_realtime_services() {
    let c = Config::embedded();
    // The embedded plan pins realtime services to CPUs 0 and 1.
    assert_eq!(recorder_cpus(&c, 4), Some(vec![2, 3]));
    // Two cores, both taken: its own configured CPU (0), SCHED_OTHER there.
    assert_eq!(recorder_cpus(&c, 2), Some(vec![0]));
}
