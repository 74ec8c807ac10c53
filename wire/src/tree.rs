//! The formation tree (docs/method.md §8a): each follower's parent, robot 0 (the
//! leader's body) at the root. Every pair (parent, child) is the paper's pair;
//! this type owns the shape, checked once, and the orders every crate walks it in.

use thiserror::Error;

use crate::msg::RobotId;

/// Why a list of parents is not a tree rooted at robot 0.
#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum TreeError {
    /// A parent that is not a robot of the fleet.
    #[error("follower {child}'s parent {parent} is not a robot of the fleet (0..={last})")]
    UnknownParent {
        /// The follower.
        child: RobotId,
        /// Its parent.
        parent: RobotId,
        /// The highest robot id.
        last: RobotId,
    },
    /// A follower that follows itself, directly or through others.
    #[error("follower {0} is its own ancestor: the parents make a cycle")]
    Cycle(RobotId),
}

/// A tree of robots rooted at robot 0. Index = robot id.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Tree {
    parent: Vec<RobotId>,
    children: Vec<Vec<RobotId>>,
    depth: Vec<usize>,
    /// Every robot, parents before children (breadth first, ids ascending per level).
    order: Vec<RobotId>,
}

impl Tree {
    /// The tree in which follower `i + 1` follows `parents[i]`.
    pub fn new(parents: &[RobotId]) -> Result<Tree, TreeError> {
        let robots = parents.len() + 1;
        let last = parents.len() as RobotId;
        let mut parent = vec![0; robots];
        let mut children = vec![Vec::new(); robots];
        for (i, &p) in parents.iter().enumerate() {
            let child = (i + 1) as RobotId;
            if p > last {
                return Err(TreeError::UnknownParent {
                    child,
                    parent: p,
                    last,
                });
            }
            parent[child as usize] = p;
            children[p as usize].push(child);
        }
        // Breadth first from the root: whoever it never reaches is on a cycle.
        let mut depth = vec![usize::MAX; robots];
        depth[0] = 0;
        let mut order = vec![0];
        let mut next = 0;
        while let Some(&at) = order.get(next) {
            next += 1;
            for &c in &children[at as usize] {
                if depth[c as usize] == usize::MAX {
                    depth[c as usize] = depth[at as usize] + 1;
                    order.push(c);
                }
            }
        }
        if let Some(lost) = (1..robots).find(|&i| depth[i] == usize::MAX) {
            return Err(TreeError::Cycle(lost as RobotId));
        }
        Ok(Tree {
            parent,
            children,
            depth,
            order,
        })
    }

    /// Robots in the tree, robot 0 included.
    pub fn robots(&self) -> usize {
        self.parent.len()
    }

    /// The parent of follower `robot` (robot 0 is its own).
    pub fn parent(&self, robot: RobotId) -> RobotId {
        self.parent[robot as usize]
    }

    /// The followers of `robot`, ids ascending.
    pub fn children(&self, robot: RobotId) -> &[RobotId] {
        &self.children[robot as usize]
    }

    /// Pairs between `robot` and robot 0 (0 for robot 0, 1 for its children).
    pub fn depth(&self, robot: RobotId) -> usize {
        self.depth[robot as usize]
    }

    /// The deepest robot's depth.
    pub fn height(&self) -> usize {
        self.depth.iter().copied().max().unwrap_or(0)
    }

    /// Robots that have followers, in id order: one leader node each.
    pub fn parents(&self) -> impl Iterator<Item = RobotId> + '_ {
        (0..self.robots() as RobotId).filter(|&r| !self.children(r).is_empty())
    }

    /// Every robot, each parent before its children.
    pub fn top_down(&self) -> &[RobotId] {
        &self.order
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chain_and_a_star() {
        let chain = Tree::new(&[0, 1, 2]).unwrap();
        assert_eq!(chain.top_down(), &[0, 1, 2, 3]);
        assert_eq!(chain.depth(3), 3);
        assert_eq!(chain.height(), 3);
        assert_eq!(chain.parents().collect::<Vec<_>>(), [0, 1, 2]);
        // The paper's tree: every follower follows robot 0.
        let star = Tree::new(&[0, 0, 0]).unwrap();
        assert_eq!(star.children(0), &[1, 2, 3]);
        assert_eq!(star.parents().collect::<Vec<_>>(), [0]);
        assert_eq!(star.height(), 1);
    }

    #[test]
    fn parents_may_come_after_their_children_in_id_order() {
        let t = Tree::new(&[2, 0, 1]).unwrap();
        assert_eq!(t.top_down(), &[0, 2, 1, 3]);
        assert_eq!(t.parent(1), 2);
        assert_eq!(t.depth(3), 3);
    }

    #[test]
    fn cycles_and_strangers_are_refused() {
        assert_eq!(Tree::new(&[2, 1]), Err(TreeError::Cycle(1)));
        assert_eq!(Tree::new(&[0, 2]), Err(TreeError::Cycle(2)));
        assert_eq!(
            Tree::new(&[0, 7]),
            Err(TreeError::UnknownParent {
                child: 2,
                parent: 7,
                last: 2
            })
        );
    }
}
