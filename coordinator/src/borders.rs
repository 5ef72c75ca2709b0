//! The event loop's side of a split sky ([`crate::regions`]): asking the regions a
//! round's plans come near, answering their questions, handing agents over. Methods of the
//! loop's state, one per event, like the rest of it.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use ntm_common::TimedTrajectory;
use ntm_net as net;
use ntm_wire::{self as wire, AgentMotion, ApprovalReply, ApprovalRequest, Handover, HandoverReply, Id, WIRE_VERSION};
use tokio::sync::mpsc;
use zenoh::query::Query;

use crate::fleet::HandoverCandidate;
use crate::planner::{Decision, RoundAgent};
use crate::regions::{Grant, Grants, MAX_GRANTS, Regions, clear_of};
use crate::{Coordinator, FinishedRound};

/// Wall time a question to another region waits for its answer: one not answered by then
/// counts as a refusal (the plan is not sent; its agent keeps what it flies).
pub const REGION_QUERY_TIMEOUT: Duration = Duration::from_millis(250);

/// What the loop keeps of a split sky.
#[derive(Debug)]
pub(crate) struct Border {
    /// The regions' geometry; this coordinator's among them.
    pub regions: Regions,
    /// Motions approved for other regions' agents.
    pub grants: Grants,
    /// A finished round whose plans wait for the regions they come near.
    pub approving: Option<Approving>,
    /// Agents being handed over: a question in flight, or one that went unanswered (the
    /// other region may have taken the agent). Fixed in rounds until the answer, or the
    /// new owner's plan, settles it.
    pub handing: BTreeSet<Id>,
    /// Agents whose handover question is in flight.
    pub asking: BTreeSet<Id>,
    /// Where the tasks that ask other regions send their answers (the loop reads them).
    pub tx: mpsc::UnboundedSender<BorderEvent>,
}

impl Border {
    /// No grants, nothing asked yet; answers go to `tx`.
    pub fn new(regions: Regions, tx: mpsc::UnboundedSender<BorderEvent>) -> Self {
        let (handing, asking) = (BTreeSet::new(), BTreeSet::new());
        Self { regions, grants: Grants::default(), approving: None, handing, asking, tx }
    }

    /// Whether a round may start: none waits for approvals.
    pub fn idle(&self) -> bool {
        self.approving.is_none()
    }

    /// The motions approved for others as fixed agents of a round (never replanned,
    /// airborne).
    pub fn fixed_agents(&self) -> impl Iterator<Item = RoundAgent> + '_ {
        self.grants.list.iter().map(|g| RoundAgent {
            id: g.agent.clone(),
            goal: g.motion.trajectory.last().position,
            committed: g.motion.clone(),
            following: Some(0),
            failures: 0,
            grounded: false,
            unconfirmed: true,
            prior: None,
            take_off_s: None,
        })
    }
}

/// A finished round waiting for the other regions' approval of its plans.
#[derive(Debug)]
pub(crate) struct Approving {
    /// The round.
    pub round: FinishedRound,
    /// Per decision of the round (same order): the motion it commits its agent to, if it
    /// asks any region.
    pub asked: Vec<Option<TimedTrajectory>>,
}

/// What a task that asked other regions reports to the loop.
#[derive(Debug)]
pub(crate) enum BorderEvent {
    /// The answers for the waiting round: per decision, whether every region asked
    /// approved its motion.
    Approved(Vec<bool>),
    /// A handover was answered, or not at all.
    HandedOver {
        /// The agent.
        agent: Id,
        /// The region asked.
        region: u32,
        /// Whether it took the agent; `None`: no answer came (it may have).
        accepted: Option<bool>,
    },
}

/// The motion a decision commits its agent to (as [`crate::fleet::FleetState::apply`]
/// records it); `None` for keep_last and an agent's own path (no new motion).
fn committed_by(decision: &Decision) -> Option<TimedTrajectory> {
    match decision {
        Decision::Follow(plan) | Decision::Hold(plan) => Some(plan.clone()),
        Decision::KeepLast(_) | Decision::KeepOwnPath => None,
    }
}

impl Coordinator {
    /// A round finished in time: its plans that come near another region wait for that
    /// region's approval (asked by a task of its own); the others, and a round that asks
    /// nobody, are published at once.
    pub(crate) async fn finish_round(&mut self, round: FinishedRound) {
        let Some(border) = self.border.as_mut() else {
            self.publish(&round).await;
            return;
        };
        // Per decision: the motion it commits to and the regions that motion asks.
        let (asked, regions): (Vec<Option<TimedTrajectory>>, Vec<Vec<u32>>) = round
            .outcome
            .decisions
            .iter()
            .map(|d| match committed_by(&d.decision) {
                Some(m) => match border.regions.asked_by(&m.trajectory) {
                    ks if ks.is_empty() => (None, ks),
                    ks => (Some(m), ks),
                },
                None => (None, Vec::new()),
            })
            .unzip();
        if asked.iter().all(Option::is_none) {
            self.publish_gated(round).await;
            return;
        }
        let mut per_region: Vec<Vec<(usize, AgentMotion)>> = vec![Vec::new(); border.regions.split.count as usize];
        for (i, (motion, ks)) in asked.iter().zip(&regions).enumerate() {
            let Some(motion) = motion else { continue };
            let agent = round.agents[round.outcome.decisions[i].index].id.clone();
            for &k in ks {
                let m = AgentMotion {
                    agent: agent.clone(),
                    time_base_s: motion.time_base_s,
                    trajectory: wire::to_rows(&motion.trajectory),
                };
                per_region[k as usize].push((i, m));
            }
        }
        let (session, keys, limits, tx) =
            (self.session.clone(), self.keys.clone(), self.service.limits, border.tx.clone());
        let (mine, n) = (border.regions.mine(), asked.len());
        self.tasks.spawn(async move {
            // Every region asked at once; each answer (or its absence) as it comes.
            let mut questions = tokio::task::JoinSet::new();
            for (k, q) in per_region.into_iter().enumerate().filter(|(_, q)| !q.is_empty()) {
                let (session, key) = (session.clone(), keys.region_approval(k as u32));
                questions.spawn(async move {
                    let (index, motions): (Vec<usize>, Vec<AgentMotion>) = q.into_iter().unzip();
                    let request = ApprovalRequest { v: WIRE_VERSION, region: mine, motions };
                    let reply: Option<ApprovalReply> =
                        net::ask(&session, key, &request, &limits, REGION_QUERY_TIMEOUT).await;
                    (index, reply.filter(|r| r.approved.len() == request.motions.len()))
                });
            }
            let mut approved = vec![true; n];
            while let Some(answer) = questions.join_next().await {
                let Ok((index, reply)) = answer else {
                    // A question that panicked: nothing it asked is approved.
                    approved = vec![false; n];
                    continue;
                };
                for (j, i) in index.into_iter().enumerate() {
                    approved[i] &= reply.as_ref().is_some_and(|r| r.approved[j]);
                }
            }
            let _ = tx.send(BorderEvent::Approved(approved));
        });
        border.approving = Some(Approving { round, asked });
    }

    /// An answer from another region's coordinator, or from the task that asked it.
    pub(crate) async fn on_border_event(&mut self, event: BorderEvent) {
        match event {
            BorderEvent::Approved(approved) => {
                let Some(waiting) = self.border.as_mut().and_then(|b| b.approving.take()) else { return };
                let mut round = waiting.round;
                let refused: Vec<usize> = (0..approved.len()).filter(|&i| !approved[i]).collect();
                self.summary.refused_at_borders += refused.len() as u64;
                self.drop_decisions(&mut round, &refused);
                if self.election.active.is_none() {
                    return;
                }
                if self.arrives_late(&round.outcome) {
                    self.summary.late_rounds += 1;
                    self.fleet.dirty = true;
                    return;
                }
                self.publish_gated(round).await;
            }
            BorderEvent::HandedOver { agent, region, accepted } => {
                let Some(b) = self.border.as_mut() else { return };
                b.asking.remove(&agent);
                if accepted.is_some() {
                    // Unanswered, it stays fixed here and is asked again at the next period.
                    b.handing.remove(&agent);
                }
                if accepted == Some(true) {
                    tracing::info!(%agent, region, "handed over");
                    self.fleet.handed_over(&agent, region);
                    self.summary.handovers_out += 1;
                }
            }
        }
    }

    /// Publishes `round` after dropping the plans that conflict with a motion approved for
    /// another region since it started (the round planned without them).
    async fn publish_gated(&mut self, mut round: FinishedRound) {
        let Some(border) = self.border.as_ref() else {
            self.publish(&round).await;
            return;
        };
        // Agents another region took while the round ran (its plan was heard) get nothing
        // from here; the others nothing that conflicts with a motion approved meanwhile.
        let conflicting: Vec<usize> = (0..round.outcome.decisions.len())
            .filter(|&i| {
                let d = &round.outcome.decisions[i];
                let agent = &round.agents[d.index].id;
                !self.fleet.owns(agent)
                    || committed_by(&d.decision)
                        .is_some_and(|m| !clear_of(&self.planner, &m, border.grants.others(agent)))
            })
            .collect();
        self.summary.refused_at_borders += conflicting.len() as u64;
        self.drop_decisions(&mut round, &conflicting);
        self.publish(&round).await;
    }

    /// Takes back the decisions `refused` of `round` (indices into its decisions): each
    /// agent keeps what it flies (keep_last of its plan, or nothing sent). The decisions
    /// left that came near what a refused agent keeps flying are taken back too, until
    /// none does (as the gate does after a refusal).
    fn drop_decisions(&self, round: &mut FinishedRound, refused: &[usize]) {
        if refused.is_empty() {
            return;
        }
        let agents = &round.agents;
        let mut dropped: BTreeSet<usize> = refused.iter().copied().collect();
        // What each dropped agent flies instead: its committed motion (and the one before an
        // unanswered plan), unless it waits on its pad.
        let kept = |i: usize| -> Vec<TimedTrajectory> {
            let a: &RoundAgent = &agents[round.outcome.decisions[i].index];
            if a.grounded {
                Vec::new()
            } else {
                std::iter::once(&a.committed).chain(a.prior.as_ref()).cloned().collect()
            }
        };
        let mut frontier: Vec<usize> = refused.to_vec();
        while let Some(i) = frontier.pop() {
            let keeps = kept(i);
            for (j, d) in round.outcome.decisions.iter().enumerate() {
                if dropped.contains(&j) {
                    continue;
                }
                let Some(m) = committed_by(&d.decision) else { continue };
                if !clear_of(&self.planner, &m, keeps.iter()) {
                    dropped.insert(j);
                    frontier.push(j);
                }
            }
        }
        let mut j = 0;
        round.outcome.decisions.retain_mut(|d| {
            let drop = dropped.contains(&j);
            j += 1;
            if !drop {
                return true;
            }
            match agents[d.index].following.filter(|_| self.fleet.owns(&agents[d.index].id)) {
                Some(seq) => {
                    d.decision = Decision::KeepLast(seq);
                    true
                }
                None => false,
            }
        });
    }

    /// Another region asks whether motions of its agents may be flown: answered at once,
    /// while this coordinator is active (a standby leaves it to the active one).
    pub(crate) fn on_approval_query(&mut self, query: Query) {
        if self.election.active.is_none() {
            return;
        }
        let Some(border) = self.border.as_mut() else { return };
        let bytes = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
        let request: ApprovalRequest = match wire::decode(&bytes, &self.service.limits) {
            Ok(r) => r,
            Err(e) => {
                tracing::debug!("an approval request dropped: {e}");
                return;
            }
        };
        // The lower region's own motions waiting for approval win over the higher's.
        let pending: Vec<(Id, TimedTrajectory)> = match &border.approving {
            Some(w) if border.regions.mine() < request.region => w
                .asked
                .iter()
                .enumerate()
                .filter_map(|(i, m)| Some((w.round.agents[w.round.outcome.decisions[i].index].id.clone(), m.clone()?)))
                .collect(),
            _ => Vec::new(),
        };
        let now = Instant::now();
        let mut approved = Vec::with_capacity(request.motions.len());
        for m in &request.motions {
            let Ok(trajectory) = wire::from_rows(&m.trajectory) else {
                approved.push(false);
                continue;
            };
            let motion = TimedTrajectory { time_base_s: m.time_base_s, trajectory };
            let ok = request.region != border.regions.mine()
                && !self.fleet.owns(&m.agent)
                && border.grants.list.len() < MAX_GRANTS
                && clear_of(
                    &self.planner,
                    &motion,
                    self.fleet
                        .own_motions(&m.agent)
                        .chain(border.grants.others(&m.agent))
                        .chain(pending.iter().filter(|(a, _)| a != &m.agent).map(|(_, t)| t)),
                );
            if ok {
                border.grants.list.push(Grant { agent: m.agent.clone(), motion, at: now });
                self.fleet.dirty = true;
            }
            approved.push(ok);
        }
        let reply = ApprovalReply { v: WIRE_VERSION, approved };
        self.tasks.spawn(async move { reply_with(query, &reply).await });
    }

    /// Another region hands an agent over: taken when this coordinator has heard its last
    /// plan, while active.
    pub(crate) fn on_handover_query(&mut self, query: Query) {
        if self.election.active.is_none() || self.border.is_none() {
            return;
        }
        let bytes = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
        let reply = match wire::decode::<Handover>(&bytes, &self.service.limits) {
            Ok(h) => match self.fleet.take_handover(h.region, &h.agent, h.seq, h.term) {
                Ok(()) => {
                    tracing::info!(agent = %h.agent, from = h.region, "taken over");
                    self.summary.handovers_in += 1;
                    HandoverReply { v: WIRE_VERSION, accepted: true, detail: String::new() }
                }
                Err(detail) => HandoverReply { v: WIRE_VERSION, accepted: false, detail },
            },
            Err(e) => HandoverReply { v: WIRE_VERSION, accepted: false, detail: e.to_string() },
        };
        self.tasks.spawn(async move { reply_with(query, &reply).await });
    }

    /// The period passed: grants that their agents' owners have superseded go, and agents
    /// that flew into another region are handed to it (only between rounds, so that no
    /// round plans an agent while it changes hands).
    pub(crate) fn on_border_tick(&mut self) {
        let (Some(border), true) = (self.border.as_mut(), self.election.active.is_some()) else { return };
        let fleet = &self.fleet;
        // A grant for an agent now ours is what our own records hold of it.
        let wall = Instant::now();
        border.grants.expire(|agent, at| fleet.owns(agent) || fleet.supersedes(agent, at, wall));
        // An unanswered handover is settled once the agent is no longer ours (the new
        // owner's plan was heard).
        border.handing.retain(|agent| fleet.owns(agent) || border.asking.contains(agent));
        let Some(now_s) = fleet.clock.now_s(Instant::now()) else { return };
        if self.running.is_some() || !border.idle() {
            return;
        }
        for HandoverCandidate { agent, region, seq, term } in fleet.hand_over_candidates(now_s) {
            if !border.asking.insert(agent.clone()) {
                continue;
            }
            border.handing.insert(agent.clone());
            let (session, keys, limits, tx) =
                (self.session.clone(), self.keys.clone(), self.service.limits, border.tx.clone());
            let mine = border.regions.mine();
            self.tasks.spawn(async move {
                let request = Handover { v: WIRE_VERSION, region: mine, agent: agent.clone(), seq, term };
                let reply: Option<HandoverReply> =
                    net::ask(&session, keys.region_handover(region), &request, &limits, REGION_QUERY_TIMEOUT).await;
                if let Some(r) = reply.as_ref().filter(|r| !r.accepted) {
                    tracing::debug!(%agent, region, "handover refused: {}", r.detail);
                }
                let accepted = reply.map(|r| r.accepted);
                let _ = tx.send(BorderEvent::HandedOver { agent, region, accepted });
            });
        }
    }
}

/// Sends `reply` to `query` (a failure is logged: the asker takes no answer as a refusal).
async fn reply_with<M: wire::WireMessage>(query: Query, reply: &M) {
    let key = query.key_expr().to_string();
    let sent = match wire::encode(reply) {
        Ok(b) => query.reply(key.clone(), b).await,
        Err(e) => query.reply_err(e.to_string()).await,
    };
    if let Err(e) = sent {
        tracing::debug!(%key, "a region's reply failed: {e}");
    }
}
