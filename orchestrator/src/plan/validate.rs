//! Reading a protocol: the file parsed ([`super::raw`]), each node resolved
//! ([`super::resolve`]), then the whole checked here: unique ids, known dependencies, acyclic,
//! no two nodes that may run at once sharing a resource; then [`super::predict`] run over it,
//! deadlines set, the timeline and critical path found, and every arm motion on it swept for
//! collisions.

use super::raw::RawProtocol;
use super::resolve::{self, At};
use super::*;

impl Protocol {
    pub fn parse(text: &str, file: &Path, ctx: &Context) -> Result<Protocol, ProtocolError> {
        let src = Source { file, text };
        let raw: RawProtocol = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let mut nodes = vec![];
        let mut ids = BTreeSet::new();
        for rn in &raw.nodes {
            let n = rn.get_ref();
            let at = At {
                src: &src,
                span: rn.span(),
                id: &n.id,
            };
            if !ids.insert(n.id.clone()) {
                return Err(at.err("id", "two nodes have this id"));
            }
            nodes.push(resolve::node(&at, n, ctx)?);
        }
        let graph = Graph::of(file, &nodes)?;
        graph.check_resources(file, &nodes)?;
        predict(file, ctx, &mut nodes, &graph.order)?;
        set_deadlines(&src, &raw, &mut nodes)?;
        let (start, makespan, critical_path) = timeline(&graph, &nodes);
        // Every arm motion on that timeline, swept for collisions.
        crate::plan::sweep::check(ctx, &nodes, &start).map_err(|r| match r.1 {
            Some(c) => ProtocolError::Refused {
                file: file.display().to_string(),
                message: r.0,
                shown: Box::new(Shown::Collision(*c)),
            },
            None => invalid(file, r.0),
        })?;
        let serial_s = nodes.iter().map(|n| n.predicted_s).sum();
        Ok(Protocol {
            name: raw.name,
            description: raw.description,
            file: file.to_path_buf(),
            nodes,
            predicted_start: start,
            predicted_makespan_s: makespan,
            critical_path,
            serial_s,
            graph: graph.g,
        })
    }
}

/// The DAG of the nodes, and an order that respects it.
struct Graph {
    g: DiGraph<usize, ()>,
    idx: Vec<NodeIndex>,
    by_id: BTreeMap<String, usize>,
    order: Vec<usize>,
}

impl Graph {
    /// Every `after` a node, and no cycle.
    fn of(file: &Path, nodes: &[Node]) -> Result<Graph, ProtocolError> {
        let mut g = DiGraph::<usize, ()>::new();
        let idx: Vec<NodeIndex> = (0..nodes.len()).map(|i| g.add_node(i)).collect();
        let by_id: BTreeMap<String, usize> = nodes
            .iter()
            .enumerate()
            .map(|(i, n)| (n.id.clone(), i))
            .collect();
        for (i, n) in nodes.iter().enumerate() {
            for d in &n.after {
                let j = *by_id.get(d).ok_or_else(|| {
                    invalid(
                        file,
                        format!("node `{}` comes after `{d}`, which is not a node", n.id),
                    )
                })?;
                g.add_edge(idx[j], idx[i], ());
            }
        }
        let order = toposort(&g, None).map_err(|c| {
            invalid(
                file,
                format!(
                    "the protocol has a cycle through node `{}`",
                    nodes[g[c.node_id()]].id
                ),
            )
        })?;
        let order = order.into_iter().map(|n| g[n]).collect();
        Ok(Graph {
            g,
            idx,
            by_id,
            order,
        })
    }

    /// Nodes that can run at the same time must not share a resource.
    fn check_resources(&self, file: &Path, nodes: &[Node]) -> Result<(), ProtocolError> {
        let (g, idx) = (&self.g, &self.idx);
        for a in 0..nodes.len() {
            for b in a + 1..nodes.len() {
                let ordered = has_path_connecting(g, idx[a], idx[b], None)
                    || has_path_connecting(g, idx[b], idx[a], None);
                if ordered {
                    continue;
                }
                if let Some(r) = nodes[a].holds.intersection(&nodes[b].holds).next() {
                    return Err(invalid(file, format!(
                        "nodes `{}` and `{}` can run at the same time and both hold {}: order them with `after`",
                        nodes[a].id, nodes[b].id, r.describe()
                    )));
                }
            }
        }
        Ok(())
    }
}

/// Each node's deadline: its own `deadline_s`, or its predicted duration × the protocol's
/// `deadline_factor` + `deadline_margin_s`.
fn set_deadlines(src: &Source, raw: &RawProtocol, nodes: &mut [Node]) -> Result<(), ProtocolError> {
    let positive = |v: &Option<Spanned<f64>>, field: &str, default: f64, lo: f64| match v {
        Some(x) if !(x.get_ref().is_finite() && *x.get_ref() >= lo && *x.get_ref() <= 1e4) => {
            Err(src.error(x.span(), field, format!("must be between {lo} and 10000")))
        }
        Some(x) => Ok(*x.get_ref()),
        None => Ok(default),
    };
    let factor = positive(
        &raw.deadline_factor,
        "deadline_factor",
        DEADLINE_FACTOR,
        1.0,
    )?;
    let margin = positive(
        &raw.deadline_margin_s,
        "deadline_margin_s",
        DEADLINE_MARGIN_S,
        0.0,
    )?;
    for (rn, n) in raw.nodes.iter().zip(nodes.iter_mut()) {
        n.deadline_s = rn
            .get_ref()
            .deadline_s
            .unwrap_or(n.predicted_s * factor + margin);
    }
    Ok(())
}

/// Earliest starts, the makespan and the critical path (node ids, first to last).
fn timeline(graph: &Graph, nodes: &[Node]) -> (Vec<f64>, f64, Vec<String>) {
    let mut start = vec![0.0; nodes.len()];
    let mut via: Vec<Option<usize>> = vec![None; nodes.len()];
    for &i in &graph.order {
        for d in &nodes[i].after {
            let j = graph.by_id[d];
            let end = start[j] + nodes[j].predicted_s;
            if end > start[i] {
                start[i] = end;
                via[i] = Some(j);
            }
        }
    }
    let (last, makespan) = (0..nodes.len())
        .map(|i| (i, start[i] + nodes[i].predicted_s))
        .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
    let mut path = vec![];
    let mut cur = (!nodes.is_empty()).then_some(last);
    while let Some(i) = cur {
        path.push(nodes[i].id.clone());
        cur = via[i];
    }
    path.reverse();
    (start, makespan, path)
}
