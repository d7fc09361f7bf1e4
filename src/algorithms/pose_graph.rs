//! SE(2) pose-graph optimisation: the back end of loop closure (issue 21).
//!
//! Nodes are robot poses in the world frame; each edge is a measured relative pose between two
//! nodes (odometry or a loop closure) with its information matrix. `optimise` moves the nodes
//! to minimise the sum of the edges' (robust) squared Mahalanobis residuals, with
//! Levenberg-Marquardt on sparse normal equations factorised by `faer`'s sparse Cholesky.
//!
//! The residual is g2o's `EdgeSE2` (and Cartographer's SPA cost up to sign):
//! `e = meas⁻¹ ⊕ (x_from⁻¹ ⊕ x_to)` as (x, y, wrapped θ). Odometry edges are plain least
//! squares by default; loop closures carry a robust loss (Huber or Cauchy) applied by
//! iteratively re-weighted least squares, so one false closure cannot fold the map.

use crate::geometry::{Pose2, wrap_angle};
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, MatMut, Par, Side};
use thiserror::Error;

/// A 3 × 3 matrix, row-major, over (x, y, θ).
pub type Mat3 = [[f64; 3]; 3];

/// What produced an edge: it decides which robust loss applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EdgeKind {
    /// Consecutive poses from the odometry (or the scan matcher's chain).
    Odometry,
    /// A relation found by matching against an older part of the map.
    LoopClosure,
}

/// A measured relative pose between two nodes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Edge {
    /// Index of the node the measurement is expressed in.
    pub from: usize,
    /// Index of the measured node.
    pub to: usize,
    /// Pose of `to` in the frame of `from`.
    pub measurement: Pose2,
    /// Information (inverse covariance) of the measurement over (x m, y m, θ rad); symmetric
    /// positive definite.
    pub information: Mat3,
    /// Odometry or loop closure.
    pub kind: EdgeKind,
}

/// Poses and the relations between them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PoseGraph {
    /// World-frame poses; node 0 is held fixed (it fixes the gauge).
    pub nodes: Vec<Pose2>,
    /// Relative-pose measurements.
    pub edges: Vec<Edge>,
}

/// A robust loss ρ(s) on the squared Mahalanobis residual s = eᵀΩe.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RobustLoss {
    /// ρ(s) = s: plain least squares.
    Squared,
    /// Quadratic up to `delta` standard deviations, linear beyond:
    /// ρ(s) = s for √s ≤ δ, else 2δ√s − δ².
    Huber {
        /// Threshold, in standard deviations (Mahalanobis units).
        delta: f64,
    },
    /// ρ(s) = c² ln(1 + s/c²): the influence of a residual falls off beyond `scale`.
    Cauchy {
        /// Scale c, in standard deviations (Mahalanobis units).
        scale: f64,
    },
}

impl RobustLoss {
    /// ρ(s).
    pub fn cost(&self, squared_norm: f64) -> f64 {
        match *self {
            RobustLoss::Squared => squared_norm,
            RobustLoss::Huber { delta } => {
                let norm = squared_norm.sqrt();
                if norm <= delta {
                    squared_norm
                } else {
                    2.0 * delta * norm - delta * delta
                }
            }
            RobustLoss::Cauchy { scale } => {
                let c2 = scale * scale;
                c2 * (squared_norm / c2).ln_1p()
            }
        }
    }

    /// The IRLS weight ρ'(s): 1 inside the quadratic zone, towards 0 for outliers.
    pub fn weight(&self, squared_norm: f64) -> f64 {
        match *self {
            RobustLoss::Squared => 1.0,
            RobustLoss::Huber { delta } => {
                let norm = squared_norm.sqrt();
                if norm <= delta { 1.0 } else { delta / norm }
            }
            RobustLoss::Cauchy { scale } => 1.0 / (1.0 + squared_norm / (scale * scale)),
        }
    }

    fn is_valid(&self) -> bool {
        match *self {
            RobustLoss::Squared => true,
            RobustLoss::Huber { delta: s } | RobustLoss::Cauchy { scale: s } => {
                s.is_finite() && s > 0.0
            }
        }
    }
}

/// Settings of `optimise`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OptimiseParams {
    /// Most linear solves (accepted and rejected Levenberg-Marquardt steps together).
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than this fraction of it.
    pub relative_cost_tolerance: f64,
    /// Loss on odometry edges.
    pub odometry_loss: RobustLoss,
    /// Loss on loop-closure edges.
    pub loop_closure_loss: RobustLoss,
    /// Initial Levenberg-Marquardt damping, as a fraction of the normal matrix's diagonal.
    pub initial_damping: f64,
}

impl Default for OptimiseParams {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            relative_cost_tolerance: 1e-9,
            odometry_loss: RobustLoss::Squared,
            // Cartographer and slam_toolbox default to Huber on loop closures; Cauchy rejects
            // gross outliers more firmly and is one setting away.
            // 3 standard deviations: a true closure's 3-dof residual exceeds it 3 % of the time.
            loop_closure_loss: RobustLoss::Huber { delta: 3.0 },
            initial_damping: 1e-4,
        }
    }
}

/// What `optimise` did.
#[derive(Clone, Debug, PartialEq)]
pub struct OptimiseReport {
    /// Linear solves made (accepted and rejected steps).
    pub iterations: usize,
    /// Whether the relative-cost tolerance was met (not merely the iteration limit).
    pub converged: bool,
    /// Σ ρ(eᵀΩe) over all edges at the start.
    pub initial_cost: f64,
    /// Σ ρ(eᵀΩe) over all edges at the end.
    pub final_cost: f64,
    /// Each edge's final robust weight ρ'(s) (1 for plain least squares).
    pub robust_weights: Vec<f64>,
    /// Loop-closure edges whose final weight is below 0.5: closures that look false.
    pub rejected_loop_closures: Vec<usize>,
}

/// Why a graph could not be optimised.
#[derive(Debug, Error, PartialEq)]
pub enum PoseGraphError {
    /// An edge names a node that does not exist.
    #[error("pose graph edge {edge}: node {node} out of range (graph has {nodes} nodes)")]
    NodeOutOfRange {
        /// Edge index.
        edge: usize,
        /// The offending node index.
        node: usize,
        /// Number of nodes.
        nodes: usize,
    },
    /// An edge joins a node to itself.
    #[error("pose graph edge {edge}: joins node {node} to itself")]
    SelfEdge {
        /// Edge index.
        edge: usize,
        /// The node.
        node: usize,
    },
    /// A measurement has a NaN or infinite component.
    #[error("pose graph edge {edge}: measurement is not finite")]
    NonFiniteMeasurement {
        /// Edge index.
        edge: usize,
    },
    /// An information matrix has a NaN or infinite entry.
    #[error("pose graph edge {edge}: information matrix is not finite")]
    NonFiniteInformation {
        /// Edge index.
        edge: usize,
    },
    /// An information matrix is not symmetric.
    #[error("pose graph edge {edge}: information matrix is not symmetric")]
    AsymmetricInformation {
        /// Edge index.
        edge: usize,
    },
    /// An information matrix is not positive definite.
    #[error("pose graph edge {edge}: information matrix is not positive definite")]
    InformationNotPositiveDefinite {
        /// Edge index.
        edge: usize,
    },
    /// A node's initial pose has a NaN or infinite component.
    #[error("pose graph node {node}: initial pose is not finite")]
    NonFiniteNode {
        /// Node index.
        node: usize,
    },
    /// A node has no chain of edges to node 0, so its pose is not determined.
    #[error("pose graph node {node}: not connected to node 0")]
    Disconnected {
        /// Node index.
        node: usize,
    },
    /// A setting is out of its range.
    #[error("pose graph optimiser: invalid setting {0}")]
    InvalidParams(&'static str),
    /// The sparse solver could not run (out of memory, or no damping made the system
    /// positive definite).
    #[error("pose graph optimiser: sparse solver failed: {0}")]
    Solver(String),
}

/// The residual `meas⁻¹ ⊕ (from⁻¹ ⊕ to)` as (x, y, θ), θ wrapped to [-π, π).
pub fn edge_residual(from: &Pose2, to: &Pose2, measurement: &Pose2) -> [f64; 3] {
    let e = measurement.between(&from.between(to));
    [e.x_m, e.y_m, e.theta_rad]
}

/// Jacobians of `edge_residual` with respect to `from` and `to`, each over (x, y, θ) in the
/// world frame (the parameters are updated additively, as in Cartographer's 2-D problem).
pub fn edge_jacobians(from: &Pose2, to: &Pose2, measurement: &Pose2) -> (Mat3, Mat3) {
    // e_t = Rmᵀ (Riᵀ (tj − ti) − tm), e_θ = θj − θi − θm.
    let (si, ci) = from.theta_rad.sin_cos();
    let (sm, cm) = measurement.theta_rad.sin_cos();
    let (sim, cim) = (from.theta_rad + measurement.theta_rad).sin_cos();
    let (dx, dy) = (to.x_m - from.x_m, to.y_m - from.y_m);
    // d(Riᵀ)/dθi · (tj − ti).
    let (ux, uy) = (-si * dx + ci * dy, -ci * dx - si * dy);
    // Rmᵀ applied to it.
    let (vx, vy) = (cm * ux + sm * uy, -sm * ux + cm * uy);
    let j_from = [[-cim, -sim, vx], [sim, -cim, vy], [0.0, 0.0, -1.0]];
    let j_to = [[cim, sim, 0.0], [-sim, cim, 0.0], [0.0, 0.0, 1.0]];
    (j_from, j_to)
}

/// Squared Mahalanobis norm eᵀΩe.
fn mahalanobis_squared(e: &[f64; 3], information: &Mat3) -> f64 {
    let mut s = 0.0;
    for r in 0..3 {
        for c in 0..3 {
            s += e[r] * information[r][c] * e[c];
        }
    }
    s
}

/// Check one edge against the graph and the rules of its data.
fn validate_edge(index: usize, edge: &Edge, nodes: usize) -> Result<(), PoseGraphError> {
    for node in [edge.from, edge.to] {
        if node >= nodes {
            return Err(PoseGraphError::NodeOutOfRange {
                edge: index,
                node,
                nodes,
            });
        }
    }
    if edge.from == edge.to {
        return Err(PoseGraphError::SelfEdge {
            edge: index,
            node: edge.from,
        });
    }
    let m = &edge.measurement;
    if !(m.x_m.is_finite() && m.y_m.is_finite() && m.theta_rad.is_finite()) {
        return Err(PoseGraphError::NonFiniteMeasurement { edge: index });
    }
    let info = &edge.information;
    if info.iter().flatten().any(|v| !v.is_finite()) {
        return Err(PoseGraphError::NonFiniteInformation { edge: index });
    }
    let scale = info.iter().flatten().fold(0.0_f64, |a, v| a.max(v.abs()));
    let asymmetric = [(0, 1), (0, 2), (1, 2)]
        .iter()
        .any(|&(r, c)| (info[r][c] - info[c][r]).abs() > 1e-9 * scale);
    if asymmetric {
        return Err(PoseGraphError::AsymmetricInformation { edge: index });
    }
    // Sylvester's criterion: every leading principal minor positive.
    let minor1 = info[0][0];
    let minor2 = info[0][0] * info[1][1] - info[0][1] * info[1][0];
    let minor3 = info[0][0] * (info[1][1] * info[2][2] - info[1][2] * info[2][1])
        - info[0][1] * (info[1][0] * info[2][2] - info[1][2] * info[2][0])
        + info[0][2] * (info[1][0] * info[2][1] - info[1][1] * info[2][0]);
    if !(minor1 > 0.0 && minor2 > 0.0 && minor3 > 0.0) {
        return Err(PoseGraphError::InformationNotPositiveDefinite { edge: index });
    }
    Ok(())
}

/// Validate nodes, edges and settings, and check that every node is tied to node 0.
fn validate(graph: &PoseGraph, params: &OptimiseParams) -> Result<(), PoseGraphError> {
    if !params.odometry_loss.is_valid() {
        return Err(PoseGraphError::InvalidParams(
            "odometry_loss: scale must be finite and > 0",
        ));
    }
    if !params.loop_closure_loss.is_valid() {
        return Err(PoseGraphError::InvalidParams(
            "loop_closure_loss: scale must be finite and > 0",
        ));
    }
    if !(params.relative_cost_tolerance.is_finite() && params.relative_cost_tolerance >= 0.0) {
        return Err(PoseGraphError::InvalidParams(
            "relative_cost_tolerance must be finite and >= 0",
        ));
    }
    if !(params.initial_damping.is_finite() && params.initial_damping > 0.0) {
        return Err(PoseGraphError::InvalidParams(
            "initial_damping must be finite and > 0",
        ));
    }
    for (node, p) in graph.nodes.iter().enumerate() {
        if !(p.x_m.is_finite() && p.y_m.is_finite() && p.theta_rad.is_finite()) {
            return Err(PoseGraphError::NonFiniteNode { node });
        }
    }
    for (index, edge) in graph.edges.iter().enumerate() {
        validate_edge(index, edge, graph.nodes.len())?;
    }
    // Union-find: a node with no path to node 0 would make the normal matrix singular.
    let mut parent: Vec<usize> = (0..graph.nodes.len()).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for edge in &graph.edges {
        let (a, b) = (root(&mut parent, edge.from), root(&mut parent, edge.to));
        parent[a.max(b)] = a.min(b);
    }
    for node in 1..graph.nodes.len() {
        if root(&mut parent, node) != 0 {
            return Err(PoseGraphError::Disconnected { node });
        }
    }
    Ok(())
}

/// Where one edge's blocks land in the upper triangle of the normal matrix.
#[derive(Clone, Copy, Debug)]
struct EdgeSlots {
    /// Block (free-node) index of `from`, None for the fixed node 0.
    from_block: Option<usize>,
    /// Block index of `to`.
    to_block: Option<usize>,
    /// Rank of the lower block among the off-diagonal blocks of the higher block's column.
    off_diagonal_rank: Option<usize>,
}

/// The normal matrix's sparsity, built once per `optimise` call and reused by every iteration
/// (numeric values in place, the symbolic Cholesky analysis once).
struct NormalStructure {
    /// Column pointers of the upper triangle, 3 columns per free node.
    col_ptr: Vec<usize>,
    /// Off-diagonal blocks above the diagonal, per block column (their count).
    off_diagonal_count: Vec<usize>,
    slots: Vec<EdgeSlots>,
    symbolic_matrix: SymbolicSparseColMat<usize>,
}

impl NormalStructure {
    fn new(graph: &PoseGraph) -> Self {
        let blocks = graph.nodes.len() - 1;
        let block_of = |node: usize| node.checked_sub(1);
        // Off-diagonal (lower, higher) block pairs, sorted by column then row, deduplicated
        // (several edges may join the same two nodes).
        let mut pairs: Vec<(usize, usize)> = graph
            .edges
            .iter()
            .filter_map(|e| {
                let (a, b) = (block_of(e.from)?, block_of(e.to)?);
                Some((a.max(b), a.min(b)))
            })
            .collect();
        pairs.sort_unstable();
        pairs.dedup();
        let mut column_start = vec![0usize; blocks + 1];
        for &(hi, _) in &pairs {
            column_start[hi + 1] += 1;
        }
        for j in 0..blocks {
            column_start[j + 1] += column_start[j];
        }
        let off_diagonal_count: Vec<usize> = (0..blocks)
            .map(|j| column_start[j + 1] - column_start[j])
            .collect();
        let dim = 3 * blocks;
        let mut col_ptr = Vec::with_capacity(dim + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for j in 0..blocks {
            let rows = &pairs[column_start[j]..column_start[j + 1]];
            for c in 0..3 {
                for &(_, lo) in rows {
                    row_idx.extend((0..3).map(|r| 3 * lo + r));
                }
                row_idx.extend((0..=c).map(|r| 3 * j + r));
                col_ptr.push(row_idx.len());
            }
        }
        let slots = graph
            .edges
            .iter()
            .map(|e| {
                let (from_block, to_block) = (block_of(e.from), block_of(e.to));
                let off_diagonal_rank = match (from_block, to_block) {
                    (Some(a), Some(b)) => {
                        let (hi, lo) = (a.max(b), a.min(b));
                        let rows = &pairs[column_start[hi]..column_start[hi + 1]];
                        rows.binary_search(&(hi, lo)).ok()
                    }
                    _ => None,
                };
                EdgeSlots {
                    from_block,
                    to_block,
                    off_diagonal_rank,
                }
            })
            .collect();
        let symbolic_matrix =
            SymbolicSparseColMat::new_checked(dim, dim, col_ptr.clone(), None, row_idx);
        Self {
            col_ptr,
            off_diagonal_count,
            slots,
            symbolic_matrix,
        }
    }

    /// Value index of entry (r, c) of the diagonal block of block column `j` (r ≤ c).
    fn diagonal(&self, j: usize, r: usize, c: usize) -> usize {
        self.col_ptr[3 * j + c] + 3 * self.off_diagonal_count[j] + r
    }

    /// Value index of entry (r, c) of the off-diagonal block of rank `rank` in block column `j`.
    fn off_diagonal(&self, j: usize, rank: usize, r: usize, c: usize) -> usize {
        self.col_ptr[3 * j + c] + 3 * rank + r
    }
}

/// aᵀ · B · c for 3 × 3 matrices, scaled by `w`.
fn weighted_atbc(a: &Mat3, b: &Mat3, c: &Mat3, w: f64) -> Mat3 {
    let mut bc = [[0.0; 3]; 3];
    for r in 0..3 {
        for k in 0..3 {
            bc[r][k] = (0..3).map(|m| b[r][m] * c[m][k]).sum();
        }
    }
    let mut out = [[0.0; 3]; 3];
    for r in 0..3 {
        for k in 0..3 {
            out[r][k] = w * (0..3).map(|m| a[m][r] * bc[m][k]).sum::<f64>();
        }
    }
    out
}

fn loss_of(kind: EdgeKind, params: &OptimiseParams) -> RobustLoss {
    match kind {
        EdgeKind::Odometry => params.odometry_loss,
        EdgeKind::LoopClosure => params.loop_closure_loss,
    }
}

/// Σ ρ(eᵀΩe) over the edges at `nodes`.
fn total_cost(nodes: &[Pose2], edges: &[Edge], params: &OptimiseParams) -> f64 {
    edges
        .iter()
        .map(|e| {
            let r = edge_residual(&nodes[e.from], &nodes[e.to], &e.measurement);
            loss_of(e.kind, params).cost(mahalanobis_squared(&r, &e.information))
        })
        .sum()
}

/// Fill `values` (upper triangle of H = Σ w JᵀΩJ) and `gradient` (Σ w JᵀΩe) at `nodes`.
fn linearise(
    nodes: &[Pose2],
    edges: &[Edge],
    params: &OptimiseParams,
    structure: &NormalStructure,
    values: &mut [f64],
    gradient: &mut [f64],
) {
    values.fill(0.0);
    gradient.fill(0.0);
    for (edge, slots) in edges.iter().zip(&structure.slots) {
        let (from, to) = (&nodes[edge.from], &nodes[edge.to]);
        let e = edge_residual(from, to, &edge.measurement);
        let info = &edge.information;
        let w = loss_of(edge.kind, params).weight(mahalanobis_squared(&e, info));
        let (j_from, j_to) = edge_jacobians(from, to, &edge.measurement);
        let omega_e: [f64; 3] = std::array::from_fn(|r| (0..3).map(|c| info[r][c] * e[c]).sum());
        for (block, jac) in [(slots.from_block, &j_from), (slots.to_block, &j_to)] {
            let Some(b) = block else { continue };
            let h = weighted_atbc(jac, info, jac, w);
            for c in 0..3 {
                for r in 0..=c {
                    values[structure.diagonal(b, r, c)] += h[r][c];
                }
                gradient[3 * b + c] += w * (0..3).map(|m| jac[m][c] * omega_e[m]).sum::<f64>();
            }
        }
        if let (Some(a), Some(b), Some(rank)) =
            (slots.from_block, slots.to_block, slots.off_diagonal_rank)
        {
            // The block sits at (rows of the lower node, columns of the higher one).
            let (lo_jac, hi_jac, hi) = if a < b {
                (&j_from, &j_to, b)
            } else {
                (&j_to, &j_from, a)
            };
            let h = weighted_atbc(lo_jac, info, hi_jac, w);
            for (r, row) in h.iter().enumerate() {
                for (c, v) in row.iter().enumerate() {
                    values[structure.off_diagonal(hi, rank, r, c)] += v;
                }
            }
        }
    }
}

/// Optimise `graph.nodes` in place (node 0 stays where it is) and report what happened.
///
/// Levenberg-Marquardt: each iteration linearises every edge at the current poses, with the
/// robust weights of the current residuals (IRLS), damps the normal matrix's diagonal, solves
/// by sparse Cholesky (fill-reducing AMD ordering, symbolic analysis once per call) and keeps
/// the step only if the robust cost falls.
pub fn optimise(
    graph: &mut PoseGraph,
    params: &OptimiseParams,
) -> Result<OptimiseReport, PoseGraphError> {
    validate(graph, params)?;
    let initial_cost = total_cost(&graph.nodes, &graph.edges, params);
    let finish = |graph: &PoseGraph, iterations, converged, final_cost| {
        let robust_weights: Vec<f64> = graph
            .edges
            .iter()
            .map(|e| {
                let r = edge_residual(&graph.nodes[e.from], &graph.nodes[e.to], &e.measurement);
                loss_of(e.kind, params).weight(mahalanobis_squared(&r, &e.information))
            })
            .collect();
        let rejected_loop_closures = graph
            .edges
            .iter()
            .zip(&robust_weights)
            .enumerate()
            .filter(|(_, (e, w))| e.kind == EdgeKind::LoopClosure && **w < 0.5)
            .map(|(i, _)| i)
            .collect();
        OptimiseReport {
            iterations,
            converged,
            initial_cost,
            final_cost,
            robust_weights,
            rejected_loop_closures,
        }
    };
    if graph.nodes.len() < 2 {
        return Ok(finish(graph, 0, true, initial_cost));
    }

    let structure = NormalStructure::new(graph);
    let symbolic = factorize_symbolic_cholesky(
        structure.symbolic_matrix.as_ref(),
        Side::Upper,
        SymmetricOrdering::Amd,
        CholeskySymbolicParams::default(),
    )
    .map_err(|e| PoseGraphError::Solver(format!("symbolic analysis: {e:?}")))?;
    let dim = 3 * (graph.nodes.len() - 1);
    let nnz = structure.symbolic_matrix.compute_nnz();
    let mut hessian = vec![0.0; nnz];
    let mut damped = vec![0.0; nnz];
    let mut gradient = vec![0.0; dim];
    let mut step = vec![0.0; dim];
    let mut factor_values = vec![0.0; symbolic.len_val()];
    let mut scratch = MemBuffer::try_new(StackReq::any_of(&[
        symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()),
        symbolic.solve_in_place_scratch::<f64>(1, Par::Seq),
    ]))
    .map_err(|_| PoseGraphError::Solver("out of memory for the factorisation".into()))?;
    let mut trial = graph.nodes.clone();
    let diagonal_positions: Vec<usize> = (1..=dim).map(|c| structure.col_ptr[c] - 1).collect();

    let mut cost = initial_cost;
    let mut damping = params.initial_damping;
    let mut iterations = 0;
    let mut converged = false;
    let mut relinearise = true;
    while iterations < params.max_iterations {
        if relinearise {
            linearise(
                &graph.nodes,
                &graph.edges,
                params,
                &structure,
                &mut hessian,
                &mut gradient,
            );
            relinearise = false;
        }
        iterations += 1;
        damped.copy_from_slice(&hessian);
        for &p in &diagonal_positions {
            // Marquardt's scaling, with a floor so an unobserved direction is still damped.
            damped[p] += damping * hessian[p].max(1e-9);
        }
        let matrix = SparseColMatRef::new(structure.symbolic_matrix.as_ref(), &damped);
        let factor = symbolic.factorize_numeric_llt(
            &mut factor_values,
            matrix,
            Side::Upper,
            LltRegularization::default(),
            Par::Seq,
            MemStack::new(&mut scratch),
            Default::default(),
        );
        let Ok(factor) = factor else {
            // Not positive definite at this damping (robust weights near zero can leave a
            // direction unobserved): damp harder and try again.
            damping *= 10.0;
            if damping > 1e12 {
                return Err(PoseGraphError::Solver(
                    "normal matrix not positive definite at any damping".into(),
                ));
            }
            continue;
        };
        for (s, g) in step.iter_mut().zip(&gradient) {
            *s = -g;
        }
        factor.solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(&mut step, dim, 1),
            Par::Seq,
            MemStack::new(&mut scratch),
        );
        for (k, node) in trial.iter_mut().enumerate().skip(1) {
            let base = &graph.nodes[k];
            let d = &step[3 * (k - 1)..3 * k];
            *node = Pose2 {
                x_m: base.x_m + d[0],
                y_m: base.y_m + d[1],
                theta_rad: wrap_angle(base.theta_rad + d[2]),
            };
        }
        let trial_cost = total_cost(&trial, &graph.edges, params);
        if trial_cost.is_finite() && trial_cost <= cost {
            let decrease = cost - trial_cost;
            graph.nodes.copy_from_slice(&trial);
            cost = trial_cost;
            damping = (damping / 10.0).max(1e-12);
            relinearise = true;
            if decrease <= params.relative_cost_tolerance * cost || cost == 0.0 {
                converged = true;
                break;
            }
        } else {
            damping *= 10.0;
            if damping > 1e12 {
                // No descent direction left at any damping: a minimum to machine precision.
                converged = true;
                break;
            }
        }
    }
    Ok(finish(graph, iterations, converged, cost))
}

/// Optimise, drop the loop closures the robust loss turned down (weight under 0.5), and
/// optimise again, up to `rounds` times (the back end's answer to false closures: Huber bounds
/// a false closure's pull, this removes it). Returns the last report and the indices (in the
/// graph as given) of the edges dropped; `graph.edges` loses them.
pub fn optimise_dropping_rejected(
    graph: &mut PoseGraph,
    params: &OptimiseParams,
    rounds: usize,
) -> Result<(OptimiseReport, Vec<usize>), PoseGraphError> {
    let mut original: Vec<usize> = (0..graph.edges.len()).collect();
    let mut dropped = Vec::new();
    let mut report = optimise(graph, params)?;
    for _ in 1..rounds.max(1) {
        if report.rejected_loop_closures.is_empty() {
            break;
        }
        let rejected = std::mem::take(&mut report.rejected_loop_closures);
        dropped.extend(rejected.iter().map(|&e| original[e]));
        let mut k = 0;
        graph.edges.retain(|_| {
            let keep = rejected.binary_search(&k).is_err();
            k += 1;
            keep
        });
        let mut k = 0;
        original.retain(|_| {
            let keep = rejected.binary_search(&k).is_err();
            k += 1;
            keep
        });
        report = optimise(graph, params)?;
    }
    dropped.sort_unstable();
    Ok((report, dropped))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    fn diagonal_information(sigma_xy_m: f64, sigma_theta_rad: f64) -> Mat3 {
        let (a, b) = (1.0 / sigma_xy_m.powi(2), 1.0 / sigma_theta_rad.powi(2));
        [[a, 0.0, 0.0], [0.0, a, 0.0], [0.0, 0.0, b]]
    }

    fn rms_position_error(estimate: &[Pose2], truth: &[Pose2]) -> f64 {
        let sum: f64 = estimate
            .iter()
            .zip(truth)
            .map(|(e, t)| e.distance_to(t).powi(2))
            .sum();
        (sum / truth.len() as f64).sqrt()
    }

    /// Odometry edges along `truth` with Gaussian noise plus a constant heading bias per step
    /// (a miscalibrated wheel base), and the nodes initialised by chaining the noisy odometry
    /// from the true first pose.
    fn noisy_odometry_graph(
        truth: &[Pose2],
        sigma_xy_m: f64,
        sigma_theta_rad: f64,
        heading_bias_rad: f64,
        rng: &mut ChaCha8Rng,
    ) -> PoseGraph {
        let nxy = Normal::new(0.0, sigma_xy_m).expect("valid sigma");
        let nth = Normal::new(0.0, sigma_theta_rad).expect("valid sigma");
        let mut nodes = vec![truth[0]];
        let mut edges = Vec::new();
        for (k, w) in truth.windows(2).enumerate() {
            let exact = w[0].between(&w[1]);
            let measurement = Pose2::new(
                exact.x_m + nxy.sample(rng),
                exact.y_m + nxy.sample(rng),
                exact.theta_rad + heading_bias_rad + nth.sample(rng),
            );
            nodes.push(nodes[k].compose(&measurement));
            edges.push(Edge {
                from: k,
                to: k + 1,
                measurement,
                information: diagonal_information(sigma_xy_m, sigma_theta_rad),
                kind: EdgeKind::Odometry,
            });
        }
        PoseGraph { nodes, edges }
    }

    /// Poses every metre around a 4 × 4 m square (4 per side, 16 in all), heading along it.
    fn square_loop() -> Vec<Pose2> {
        let mut poses = Vec::new();
        let mut pose = Pose2::default();
        for side in 0..4 {
            for step in 0..4 {
                poses.push(pose);
                let turn = if step == 3 && side < 3 {
                    std::f64::consts::FRAC_PI_2
                } else {
                    0.0
                };
                pose = pose.compose(&Pose2::new(1.0, 0.0, 0.0));
                pose = Pose2::new(pose.x_m, pose.y_m, pose.theta_rad + turn);
            }
        }
        poses
    }

    fn loop_closure(truth: &[Pose2], from: usize, to: usize, measurement: Option<Pose2>) -> Edge {
        Edge {
            from,
            to,
            measurement: measurement.unwrap_or_else(|| truth[from].between(&truth[to])),
            information: diagonal_information(0.05, 0.02),
            kind: EdgeKind::LoopClosure,
        }
    }

    #[test]
    fn one_exact_closure_removes_most_of_the_square_loops_drift() {
        let truth = square_loop();
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let mut graph = noisy_odometry_graph(&truth, 0.02, 0.01, 0.02, &mut rng);
        let odometry_rms = rms_position_error(&graph.nodes, &truth);
        graph.edges.push(loop_closure(&truth, 15, 0, None));
        let report = optimise(&mut graph, &OptimiseParams::default()).expect("valid graph");
        let optimised_rms = rms_position_error(&graph.nodes, &truth);
        eprintln!(
            "square loop: odometry RMS {odometry_rms:.4} m, optimised {optimised_rms:.4} m, \
             {} iterations, cost {:.3} -> {:.3}",
            report.iterations, report.initial_cost, report.final_cost
        );
        assert!(report.converged);
        assert!(report.final_cost < report.initial_cost);
        assert!(
            optimised_rms < 0.3 * odometry_rms,
            "odometry {odometry_rms} m, optimised {optimised_rms} m"
        );
    }

    fn random_pose(rng: &mut ChaCha8Rng) -> Pose2 {
        Pose2::new(
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
            rng.random_range(-3.1..3.1),
        )
    }

    #[test]
    // `p` names both the perturbed parameter and the Jacobian's column.
    #[allow(clippy::needless_range_loop)]
    fn analytic_jacobians_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let h = 1e-6;
        for _ in 0..200 {
            let (from, to, meas) = (
                random_pose(&mut rng),
                random_pose(&mut rng),
                random_pose(&mut rng),
            );
            let (j_from, j_to) = edge_jacobians(&from, &to, &meas);
            for (which, analytic) in [(0, j_from), (1, j_to)] {
                for p in 0..3 {
                    let nudge = |d: f64| {
                        let mut x = [from, to];
                        let v = &mut x[which];
                        match p {
                            0 => v.x_m += d,
                            1 => v.y_m += d,
                            _ => v.theta_rad += d,
                        }
                        edge_residual(&x[0], &x[1], &meas)
                    };
                    let (plus, minus) = (nudge(h), nudge(-h));
                    for r in 0..3 {
                        let diff = if r == 2 {
                            wrap_angle(plus[r] - minus[r])
                        } else {
                            plus[r] - minus[r]
                        };
                        let numeric = diff / (2.0 * h);
                        assert!(
                            (numeric - analytic[r][p]).abs() < 1e-6,
                            "d e{r} / d {}{p}: analytic {} numeric {numeric}",
                            ["from", "to"][which],
                            analytic[r][p]
                        );
                    }
                }
            }
        }
    }

    /// Two laps of the square with closures between the laps, noisy odometry.
    fn two_lap_graph() -> (Vec<Pose2>, PoseGraph) {
        let lap = square_loop();
        let truth: Vec<Pose2> = lap.iter().chain(&lap).copied().collect();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut graph = noisy_odometry_graph(&truth, 0.03, 0.03, 0.0, &mut rng);
        for k in (0..16).step_by(3) {
            graph.edges.push(loop_closure(&truth, k + 16, k, None));
        }
        (truth, graph)
    }

    #[test]
    fn a_false_closure_folds_the_map_only_without_a_robust_loss() {
        let (truth, clean) = two_lap_graph();
        // Node 24 (second lap) claimed to be 3 m off from node 2 (first lap).
        let mut false_measurement = truth[2].between(&truth[24]);
        false_measurement.x_m += 3.0;
        let mut corrupted = clean.clone();
        corrupted
            .edges
            .push(loop_closure(&truth, 2, 24, Some(false_measurement)));
        let false_edge = corrupted.edges.len() - 1;

        // How far the false closure moves the solution, against the same loss without it.
        let shift = |loss: RobustLoss| {
            let params = OptimiseParams {
                loop_closure_loss: loss,
                ..OptimiseParams::default()
            };
            let mut reference = clean.clone();
            optimise(&mut reference, &params).expect("valid graph");
            let mut with_false = corrupted.clone();
            let report = optimise(&mut with_false, &params).expect("valid graph");
            let moved = rms_position_error(&with_false.nodes, &reference.nodes);
            eprintln!(
                "{loss:?}: false closure moves the solution by {moved:.4} m RMS \
                 (no-false RMS against truth {:.4} m); flagged {:?}",
                rms_position_error(&reference.nodes, &truth),
                report.rejected_loop_closures
            );
            (moved, report.rejected_loop_closures)
        };
        let (plain_moved, plain_flagged) = shift(RobustLoss::Squared);
        assert!(plain_flagged.is_empty());
        assert!(
            plain_moved > 0.5,
            "plain least squares moved {plain_moved} m"
        );
        // Huber's pull is bounded, not zero: the map bends a little but does not fold.
        let (huber_moved, huber_flagged) = shift(RobustLoss::Huber { delta: 1.0 });
        assert_eq!(huber_flagged, vec![false_edge]);
        assert!(huber_moved < 0.15, "Huber moved {huber_moved} m");
        assert!(huber_moved < plain_moved / 5.0);
        // Cauchy's influence falls off as 1/residual: the false closure is all but ignored.
        let (cauchy_moved, cauchy_flagged) = shift(RobustLoss::Cauchy { scale: 3.0 });
        assert_eq!(cauchy_flagged, vec![false_edge]);
        assert!(cauchy_moved < 0.02, "Cauchy moved {cauchy_moved} m");
        assert!(cauchy_moved < huber_moved / 3.0);
    }

    #[test]
    fn the_first_node_does_not_move() {
        let (_, mut graph) = two_lap_graph();
        let first = Pose2::new(1.5, -2.0, 0.7);
        graph.nodes[0] = first;
        optimise(&mut graph, &OptimiseParams::default()).expect("valid graph");
        assert_eq!(graph.nodes[0], first);
    }

    fn small_graph() -> PoseGraph {
        let truth = square_loop();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        noisy_odometry_graph(&truth[..4], 0.03, 0.03, 0.0, &mut rng)
    }

    #[test]
    fn each_bad_input_names_its_edge_or_node() {
        let base = small_graph();
        let expect = |edit: &dyn Fn(&mut PoseGraph), want: PoseGraphError| {
            let mut g = base.clone();
            edit(&mut g);
            assert_eq!(optimise(&mut g, &OptimiseParams::default()), Err(want));
        };
        expect(
            &|g| g.edges[1].to = 9,
            PoseGraphError::NodeOutOfRange {
                edge: 1,
                node: 9,
                nodes: 4,
            },
        );
        expect(
            &|g| g.edges[2].from = 3,
            PoseGraphError::SelfEdge { edge: 2, node: 3 },
        );
        expect(
            &|g| g.edges[0].measurement.y_m = f64::NAN,
            PoseGraphError::NonFiniteMeasurement { edge: 0 },
        );
        expect(
            &|g| g.edges[1].information[2][2] = f64::INFINITY,
            PoseGraphError::NonFiniteInformation { edge: 1 },
        );
        expect(
            &|g| g.edges[2].information[0][1] = 5.0,
            PoseGraphError::AsymmetricInformation { edge: 2 },
        );
        expect(
            &|g| g.edges[1].information[1][1] = -1.0,
            PoseGraphError::InformationNotPositiveDefinite { edge: 1 },
        );
        expect(
            &|g| g.edges[0].information = [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            PoseGraphError::InformationNotPositiveDefinite { edge: 0 },
        );
        expect(
            &|g| g.nodes[2].theta_rad = f64::NAN,
            PoseGraphError::NonFiniteNode { node: 2 },
        );
        expect(
            &|g| {
                g.edges.remove(2);
            },
            PoseGraphError::Disconnected { node: 3 },
        );
        let mut g = base.clone();
        let bad = OptimiseParams {
            loop_closure_loss: RobustLoss::Cauchy { scale: 0.0 },
            ..OptimiseParams::default()
        };
        assert!(matches!(
            optimise(&mut g, &bad),
            Err(PoseGraphError::InvalidParams(_))
        ));
    }

    fn garbage_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            -10.0..10.0f64,
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(-1e300),
            Just(0.0),
        ]
    }

    proptest! {
        #[test]
        fn random_edges_never_panic(
            edges in prop::collection::vec(
                (0usize..7, 0usize..7, prop::array::uniform3(garbage_f64()),
                 prop::array::uniform9(garbage_f64()), any::<bool>()),
                0..10,
            ),
        ) {
            let mut graph = small_graph();
            for (from, to, m, info, is_loop) in edges {
                graph.edges.push(Edge {
                    from,
                    to,
                    measurement: Pose2 { x_m: m[0], y_m: m[1], theta_rad: m[2] },
                    information: [
                        [info[0], info[1], info[2]],
                        [info[3], info[4], info[5]],
                        [info[6], info[7], info[8]],
                    ],
                    kind: if is_loop { EdgeKind::LoopClosure } else { EdgeKind::Odometry },
                });
            }
            // Either a clear error or finite poses; never a panic or a NaN pose.
            if optimise(&mut graph, &OptimiseParams::default()).is_ok() {
                prop_assert!(graph.nodes.iter().all(|p| p.x_m.is_finite() && p.theta_rad.is_finite()));
            }
        }
    }
}
