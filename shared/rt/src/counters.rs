//! The loop counters every service writes at exit as
//! `<service>_stage.json` (next to its `<service>_stage.hgrm`), and that
//! the latency audit reads back: one type for the writer and the reader, so
//! a key cannot be renamed on one side only.
use serde::{Deserialize, Serialize};

/// What a service did in its loop, from a mark to exit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LoopCounts {
    /// Time from the mark to exit, ms.
    pub span_ms: u64,
    /// Calls into the system allocator by the loop's thread.
    pub thread_allocations: u64,
    /// Calls into the system allocator by any thread of the process.
    pub process_allocations: u64,
    /// Major page faults of the process (a page read from disk).
    pub major_page_faults: u64,
    /// Minor page faults of the process (a page mapped without I/O).
    pub minor_page_faults: u64,
}

/// The body of `<service>_stage.json`: `loop` counts from the loop's first
/// pass, `warm` from a second mark once the loop has run a while (null when
/// a mark was never taken, e.g. the loop ran shorter).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StageCounters {
    /// The service's name (`wecc`, `can_io`, ...).
    pub service: String,
    /// Loop cycles the service ran.
    pub cycles: u64,
    /// Samples in its stage histogram.
    pub stage_samples: u64,
    /// Counted from the loop's first pass.
    #[serde(rename = "loop")]
    pub loop_counts: Option<LoopCounts>,
    /// Counted from the warm mark.
    pub warm: Option<LoopCounts>,
}

impl StageCounters {
    /// The file's text: one JSON object and a newline. Written at exit, off
    /// the hot path (it allocates).
    pub fn to_json(&self) -> String {
        let mut s = serde_json::to_string(self).expect("plain numbers and a string serialize");
        s.push('\n');
        s
    }

    /// Reads the file's text back; None when it is not this object.
    pub fn from_json(text: &str) -> Option<StageCounters> {
        serde_json::from_str(text).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_file_keeps_its_keys_and_round_trips() {
        let c = StageCounters {
            service: "wecc".into(),
            cycles: 250,
            stage_samples: 249,
            loop_counts: Some(LoopCounts {
                span_ms: 2500,
                thread_allocations: 3,
                process_allocations: 4,
                major_page_faults: 0,
                minor_page_faults: 17,
            }),
            warm: None,
        };
        let text = c.to_json();
        assert!(text.ends_with('\n'));
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(
            keys,
            ["cycles", "loop", "service", "stage_samples", "warm"],
            "{text}"
        );
        assert_eq!(v["loop"]["span_ms"], 2500);
        assert_eq!(v["loop"]["minor_page_faults"], 17);
        assert!(v["warm"].is_null());
        assert_eq!(StageCounters::from_json(&text), Some(c));
        assert_eq!(StageCounters::from_json("garbage"), None);
    }
}
