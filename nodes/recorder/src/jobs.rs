//! Which sweep job a recorded message belongs to. A sweep's bag holds the control node's job
//! assignments and the workers' reports on the `sweep` topic; a worker runs one job at a time,
//! so a message a worker published between the assignment of a job to it and its report of
//! that job belongs to that job. The times compared are the publishers' own (each header's
//! `wall_time_ns`): the recorder's log times come from one reader thread per topic, so a report
//! can be logged before the last ECG block its worker published ahead of it.

use std::collections::BTreeMap;

use cardiotwin_msgs::{Message, SweepCommand};
use serde::Serialize;

use crate::error::BagError;
use crate::read::{BagVisitor, ChannelRec, MessageHeader};

/// One job of a recorded sweep.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct JobWindow {
    pub job_id: String,
    pub worker: String,
    /// Publication time of the assignment and of the report, Unix ns.
    pub assigned_ns: u64,
    pub reported_ns: Option<u64>,
    /// "done", "failed", or "unfinished" (no report in the bag).
    pub outcome: String,
}

/// The jobs of a bag, in the order they were handed out.
#[derive(Debug, Default)]
pub struct SweepJobs {
    pub jobs: Vec<JobWindow>,
}

impl SweepJobs {
    /// Notes one `sweep` message (an assignment or a report); other actions are ignored.
    pub fn on_command(&mut self, cmd: &SweepCommand) {
        let log_time_ns = u64::try_from(cmd.header.wall_time_ns).unwrap_or(0);
        let Ok(v) = serde_json::from_str::<serde_json::Value>(&cmd.spec_json) else {
            return;
        };
        let text = |v: &serde_json::Value| v.as_str().unwrap_or_default().to_string();
        match cmd.action.as_str() {
            "job" => self.jobs.push(JobWindow {
                job_id: text(&v["job"]["id"]),
                worker: text(&v["worker"]),
                assigned_ns: log_time_ns,
                reported_ns: None,
                outcome: "unfinished".into(),
            }),
            "result" => {
                let (job_id, worker) = (text(&v["job_id"]), text(&v["worker"]));
                if let Some(w) =
                    self.jobs.iter_mut().rev().find(|w| {
                        w.job_id == job_id && w.worker == worker && w.reported_ns.is_none()
                    })
                {
                    w.reported_ns = Some(log_time_ns);
                    w.outcome = if v["result"].is_null() {
                        "failed".into()
                    } else {
                        "done".into()
                    };
                }
            }
            _ => {}
        }
    }

    /// The job that published `header`'s message, if any: the one its node was running when
    /// it published it.
    pub fn job_of(&self, header: &cardiotwin_msgs::Header) -> Option<&str> {
        let (source_node, log_time_ns) = (
            header.source_node.as_str(),
            u64::try_from(header.wall_time_ns).unwrap_or(0),
        );
        self.jobs
            .iter()
            .rev()
            .find(|w| {
                w.worker == source_node
                    && w.assigned_ns <= log_time_ns
                    && w.reported_ns.is_none_or(|r| log_time_ns <= r)
            })
            .map(|w| w.job_id.as_str())
    }

    /// Jobs by id, each with its windows (a job handed on after a worker went silent has two).
    pub fn by_id(&self) -> BTreeMap<&str, Vec<&JobWindow>> {
        let mut m: BTreeMap<&str, Vec<&JobWindow>> = BTreeMap::new();
        for w in &self.jobs {
            m.entry(w.job_id.as_str()).or_default().push(w);
        }
        m
    }
}

impl BagVisitor for SweepJobs {
    fn message(
        &mut self,
        _c: &ChannelRec,
        _h: &MessageHeader,
        data: &[u8],
    ) -> Result<(), BagError> {
        if cardiotwin_msgs::peek_schema(data).is_ok_and(|s| s == SweepCommand::schema_id())
            && let Ok(cmd) = SweepCommand::decode(data)
        {
            self.on_command(&cmd);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(action: &str, json: &str, t: i64) -> SweepCommand {
        SweepCommand {
            header: header("control", t),
            action: action.into(),
            spec_json: json.into(),
            ..SweepCommand::default()
        }
    }

    fn header(node: &str, t: i64) -> cardiotwin_msgs::Header {
        cardiotwin_msgs::Header {
            source_node: node.into(),
            wall_time_ns: t,
            ..cardiotwin_msgs::Header::default()
        }
    }

    #[test]
    fn messages_belong_to_the_job_their_worker_ran_then() {
        let mut j = SweepJobs::default();
        j.on_command(&cmd("job", r#"{"worker":"w1","job":{"id":"a"}}"#, 10));
        j.on_command(&cmd("job", r#"{"worker":"w2","job":{"id":"b"}}"#, 11));
        j.on_command(&cmd(
            "result",
            r#"{"worker":"w1","job_id":"a","result":{}}"#,
            20,
        ));
        j.on_command(&cmd("job", r#"{"worker":"w1","job":{"id":"c"}}"#, 21));
        j.on_command(&cmd(
            "result",
            r#"{"worker":"w2","job_id":"b","result":null,"error":"x"}"#,
            30,
        ));
        j.on_command(&cmd("nonsense", "{", 31));
        assert_eq!(j.job_of(&header("w1", 15)), Some("a"));
        assert_eq!(j.job_of(&header("w1", 20)), Some("a"));
        assert_eq!(j.job_of(&header("w1", 25)), Some("c"));
        assert_eq!(j.job_of(&header("w2", 29)), Some("b"));
        assert_eq!(j.job_of(&header("w2", 31)), None);
        assert_eq!(j.job_of(&header("w1", 5)), None);
        let outcomes: Vec<&str> = j.jobs.iter().map(|w| w.outcome.as_str()).collect();
        assert_eq!(outcomes, ["done", "failed", "unfinished"]);
        assert_eq!(j.by_id().len(), 3);
    }
}
