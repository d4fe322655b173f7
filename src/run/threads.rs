//! How many worker threads each job's pool gets.
//!
//! The rule (README.md, "Command line"): the thread budget is the number of cores this process
//! may use, capped by `--threads`; jobs run side by side (`--concurrent`) split the budget,
//! each pool `max(1, floor(budget / jobs))` threads, the remainder one more thread each for
//! the first jobs, so that the pools together use the budget and no more while there are at
//! least as many threads as jobs. A fair share rather than a pool of the whole budget each:
//! on a node that runs many jobs, full pools would start jobs x budget threads, all of them
//! spinning for work at each fork-join of a step.
//!
//! The cores this process may use are what the operating system grants it
//! ([`std::thread::available_parallelism`]: the affinity mask and a cgroup CPU quota), capped
//! by SLURM_CPUS_PER_TASK where Slurm sets it: a Slurm allocation without task affinity
//! leaves the mask at the whole node.

/// A source of the core count, for testing the rule without the machine's own values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CoreLimits {
    /// Cores the operating system grants the process (affinity mask, cgroup quota).
    pub granted: usize,
    /// SLURM_CPUS_PER_TASK, where set and a positive integer.
    pub slurm_cpus_per_task: Option<usize>,
}

impl CoreLimits {
    /// The limits of this process: [`std::thread::available_parallelism`] (1 if unknown) and
    /// the environment's SLURM_CPUS_PER_TASK.
    pub fn of_this_process() -> CoreLimits {
        CoreLimits {
            granted: std::thread::available_parallelism().map_or(1, |n| n.get()),
            slurm_cpus_per_task: std::env::var("SLURM_CPUS_PER_TASK")
                .ok()
                .and_then(|v| v.trim().parse().ok())
                .filter(|&n: &usize| n > 0),
        }
    }

    /// The cores this process may use: the granted cores, capped by SLURM_CPUS_PER_TASK.
    pub fn cores(&self) -> usize {
        let granted = self.granted.max(1);
        self.slurm_cpus_per_task.map_or(granted, |s| granted.min(s))
    }

    /// The thread budget of one `lbdem run`: the cores, capped by `--threads` when given.
    pub fn budget(&self, threads: Option<usize>) -> usize {
        threads.map_or(self.cores(), |t| t.max(1).min(self.cores()))
    }
}

/// The pool size of each of `jobs` jobs run side by side on `budget` threads, in job order:
/// `max(1, floor(budget / jobs))`, plus one for each of the first `budget mod jobs` jobs when
/// there are more threads than jobs. Empty for no jobs.
pub fn pool_sizes(budget: usize, jobs: usize) -> Vec<usize> {
    if jobs == 0 {
        return Vec::new();
    }
    let budget = budget.max(1);
    let share = (budget / jobs).max(1);
    let extra = if budget > jobs { budget % jobs } else { 0 };
    (0..jobs).map(|k| share + usize::from(k < extra)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_split_the_budget() {
        assert_eq!(pool_sizes(16, 1), vec![16]);
        assert_eq!(pool_sizes(16, 4), vec![4, 4, 4, 4]);
        assert_eq!(pool_sizes(16, 3), vec![6, 5, 5]);
        assert_eq!(pool_sizes(2, 2), vec![1, 1]);
        assert_eq!(pool_sizes(3, 2), vec![2, 1]);
        // More jobs than threads: one thread each, the fewest a job can run on.
        assert_eq!(pool_sizes(2, 3), vec![1, 1, 1]);
        assert_eq!(pool_sizes(0, 2), vec![1, 1]);
        assert!(pool_sizes(4, 0).is_empty());
        for budget in 1..40 {
            for jobs in 1..budget {
                let p = pool_sizes(budget, jobs);
                assert_eq!(p.iter().sum::<usize>(), budget, "{budget} / {jobs}");
                assert!(p.iter().max().unwrap() - p.iter().min().unwrap() <= 1);
            }
        }
    }

    #[test]
    fn budget_respects_affinity_slurm_and_threads() {
        let node = CoreLimits {
            granted: 64,
            slurm_cpus_per_task: None,
        };
        assert_eq!(node.budget(None), 64);
        assert_eq!(node.budget(Some(8)), 8);
        // --threads caps, it does not oversubscribe the granted cores.
        assert_eq!(node.budget(Some(128)), 64);
        assert_eq!(node.budget(Some(0)), 1);
        let slurm = CoreLimits {
            granted: 64,
            slurm_cpus_per_task: Some(16),
        };
        assert_eq!(slurm.budget(None), 16);
        assert_eq!(slurm.budget(Some(4)), 4);
        assert_eq!(slurm.budget(Some(32)), 16);
        // An affinity mask narrower than the Slurm request wins.
        let masked = CoreLimits {
            granted: 2,
            slurm_cpus_per_task: Some(16),
        };
        assert_eq!(masked.budget(None), 2);
        let unknown = CoreLimits {
            granted: 0,
            slurm_cpus_per_task: None,
        };
        assert_eq!(unknown.budget(None), 1);
    }
}
