//! The run's end: the agents settle, the record gets every event it is missing (fetched from
//! the agents' logs), the summary is read from the scheduler's records and the bench world,
//! and the report and the MCAP file are written. A summary that cannot be written makes the
//! run no success, whatever happened.

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use protocol::RunStage;

use super::drive::Driven;
use super::node::Exec;
use super::pace::settle;
use super::{results, Run, Summary, TipReport};
use crate::fill;
use crate::scheduler::Outcome;

pub(super) async fn finish(run: Run<'_>, exec: &Exec, driven: Driven, t_wall: Instant) -> Summary {
    let Driven { sched, abort_ms } = driven;
    let Run {
        session,
        proto,
        emb,
        record,
        opts,
        hands,
        arms_used,
        arms,
        fail,
        board,
        status_pub,
        mut watch,
        token,
        hb,
        books,
        gate,
        bench,
        tips,
        ..
    } = run;
    let fail_before_start = fail.is_some();
    let results = results(&sched, &proto, opts.time_scale);
    let outcome = sched
        .outcome()
        .cloned()
        .unwrap_or(Outcome::Aborted("no outcome".into()));
    if outcome != Outcome::Succeeded {
        if let Some(w) = outcome.reason() {
            let kind = if matches!(outcome, Outcome::Aborted(_)) {
                "aborted"
            } else {
                "failed"
            };
            exec.say(format!("run {kind}: {w}"));
        }
    }
    if let Some(h) = &hb {
        h.unwatch();
    }
    let heartbeat = match hb {
        Some(h) => tokio::task::spawn_blocking(move || h.end(Duration::from_millis(500)))
            .await
            .ok(),
        None => None,
    };
    watch.bg.abort_all();
    // Each hand's state after the end (held, stopped, latched) belongs in the record: wait
    // until none is still running a command (and, after an e-stop, until every hand shows its
    // latch: an idle hand gets the e-stop as late as a busy one), then stop recording states.
    // Before the run's token goes: what the agents do because it went is not this run's record.
    let hand_list: Vec<String> = hands.iter().cloned().collect();
    let latch = watch.estopped.load(Ordering::SeqCst);
    settle(&watch.activities, &hand_list, latch, Duration::from_secs(1)).await;
    if let Some(t) = watch.states.take() {
        t.abort();
    }
    drop(token);
    // The record must hold every event of every agent of the run: the hands' and the arms'
    // logs are read for what it is missing (a partition may have eaten live events).
    let (record_gaps, arm_recovered) = if fail_before_start {
        (vec![], 0)
    } else {
        let (mut gaps, (arm_gaps, n)) = tokio::join!(
            fill::finish(session, &books, &gate, &hand_list, opts.fill_patience),
            arms.finish(&arms_used, &record, opts.fill_patience),
        );
        gaps.extend(arm_gaps);
        (gaps, n)
    };

    if !record_gaps.is_empty() {
        exec.say(format!(
            "the record is INCOMPLETE: {}",
            record_gaps
                .iter()
                .map(|g| format!("{} seq {}..{}: {}", g.hand, g.from_seq, g.to_seq, g.why))
                .collect::<Vec<_>>()
                .join("; ")
        ));
    }
    let (clocks, events, events_recovered) = {
        let b = fill::lock(&books);
        (
            b.clocks.all(),
            hand_list.iter().map(|h| b.seqs.count(h)).sum(),
            b.recovered + arm_recovered,
        )
    };
    let makespan = makespan(&results);
    // Each hand's pace, read once (a guard held in the literal below would lock it twice).
    let (time_scale_achieved, tick_jitter_ms): (BTreeMap<String, f64>, BTreeMap<String, f64>) = {
        let p = watch.paces.lock().unwrap_or_else(|e| e.into_inner());
        (
            p.iter()
                .filter_map(|(h, x)| x.achieved().map(|a| (h.clone(), a)))
                .collect(),
            p.iter().map(|(h, x)| (h.clone(), x.jitter_ms)).collect(),
        )
    };
    // One snapshot of the bench (a guard held in the literal below would lock it twice).
    let end_bench = bench.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let summary = Summary {
        run: opts.run_id.clone(),
        protocol: proto.name.clone(),
        embodiment: emb.name.clone(),
        succeeded: outcome == Outcome::Succeeded,
        outcome,
        nodes: results,
        makespan_s: makespan,
        objects: end_bench.moved(),
        liquid: end_bench.liquid.clone(),
        tips: tip_reports(&tips),
        predicted_makespan_s: proto.predicted_makespan_s,
        critical_path: proto.critical_path.clone(),
        makespan_over_critical_path: makespan / proto.predicted_makespan_s.max(1e-9),
        serial_s: proto.serial_s,
        wall_s: t_wall.elapsed().as_secs_f64(),
        time_scale: opts.time_scale,
        abort_ms,
        clocks,
        events,
        events_recovered,
        record_complete: record_gaps.is_empty() && !fail_before_start,
        record_gaps,
        refused_events: gate.refused(),
        refused_run_controls: watch.refused_controls.load(Ordering::Relaxed),
        heartbeat,
        time_scale_achieved,
        tick_jitter_ms,
    };
    close(
        &record,
        &board,
        status_pub,
        exec.robot_now(),
        summary,
        &opts.run_id,
    )
    .await
}

/// Robot time from the first start to the last end.
fn makespan(results: &[super::NodeResult]) -> f64 {
    let starts = results
        .iter()
        .filter_map(|r| r.start_s)
        .fold(f64::INFINITY, f64::min);
    let ends = results.iter().filter_map(|r| r.end_s).fold(0.0, f64::max);
    if starts.is_finite() {
        ends - starts
    } else {
        0.0
    }
}

fn tip_reports(tips: &super::node::Tips) -> Vec<TipReport> {
    tips.lock()
        .unwrap_or_else(|e| e.into_inner())
        .iter()
        .map(|(node, c, t)| TipReport {
            node: node.clone(),
            pipette: c.pipette.clone(),
            vessel: c.vessel.clone(),
            lateral_mm: t.lateral_mm,
            depth_mm: t.depth_mm,
            angle_deg: t.angle_deg,
        })
        .collect()
}

/// The record's end: the board's last stage, the summary (a summary that cannot be written
/// makes the run no success), the report and the MCAP file.
async fn close(
    record: &crate::record::Record,
    board: &crate::status::Board,
    status_pub: tokio::task::JoinHandle<()>,
    t_s: f64,
    mut summary: Summary,
    run: &str,
) -> Summary {
    board.update(t_s, |s| {
        (s.stage, s.reason) = match &summary.outcome {
            Outcome::Succeeded => (RunStage::Succeeded, None),
            Outcome::Unverified => (RunStage::Unverified, None),
            Outcome::Failed(w) => (RunStage::Failed, Some(w.clone())),
            Outcome::Aborted(w) => (RunStage::Aborted, Some(w.clone())),
        }
    });
    let _ = tokio::time::timeout(Duration::from_secs(2), status_pub).await;
    record.log("status", &board.snapshot());
    record.log("run_ended", &summary);
    if let Err(e) = record.summary(&summary) {
        // The record does not close: whatever happened, the run cannot count as a success.
        let why = format!(
            "{}: summary.json could not be written: {e}",
            record.dir.display()
        );
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), "orchestrator: RUN RECORD FAILED: {why}");
        summary.succeeded = false;
        summary.outcome = Outcome::Aborted(why);
    }
    // The report and the MCAP file are CPU work: on the blocking pool, off the runtime.
    let (dir, run) = (record.dir.clone(), run.to_string());
    let _ = tokio::task::spawn_blocking(move || {
        match crate::report::write(&dir) {
            Ok(w) if w.problems.is_empty() => {}
            Ok(w) => tracing::warn!(
                "{}: written from a damaged record: {}",
                w.file.display(),
                w.problems
                    .iter()
                    .map(|p| p.to_string())
                    .collect::<Vec<_>>()
                    .join("; ")
            ),
            Err(e) => tracing::warn!("no report: {e}"),
        }
        if let Err(e) = crate::mcap::write(&dir, &run) {
            tracing::warn!("no MCAP recording: {e}");
        }
    })
    .await;
    summary
}
