-- The questions of docs/queries.py in SQL, over the views of `tirl query` (DuckDB; see
-- tirl_logging/query.py): no project code inside the SQL. Run them all, or one:
--
--     tirl query docs/queries.sql --out runs
--     tirl query "select experiment, count(*) from runs group by 1" --out runs --format csv
--
-- Each statement's first comment line names the question (the same name as in docs/queries.py);
-- tests/test_logging_sql.py runs both files over a real store and checks the answers agree.
--
-- Every question answers for one reading of the paper: the paper reading (variant = 'paper', and
-- the no-teacher baseline where it takes part). A store of `tirl reproduce` holds eleven readings
-- of Exp 2-4 at the same sparsities and seeds: without the filter they would be pooled (Exp 2 at
-- sparsity 0.6 would count 34 "seeds"). Ask another reading by its label (records.VARIANTS:
-- variant = 'td_gate=abs', 'literal'...), or group by variant to compare them.

-- q1_exp2_length_after_the_swap: Exp 2 (paper reading), mean episode length per sparsity over
-- episodes 120-140 (the teacher turns erroneous at 120), with the spread over seeds.
with per_seed as (
    select sparsity, seed, avg(length) as mean_length
    from episodes
    where experiment = 'exp2' and variant = 'paper' and episode between 120 and 140
    group by sparsity, seed)
select sparsity, count(*) as seeds, avg(mean_length) as mean_length, stddev_samp(mean_length) as sd_over_seeds
from per_seed group by sparsity order by sparsity;

-- q2_followed_inside_vs_outside_the_zone: fraction of instructions followed inside vs outside each
-- teacher's zone, per experiment and teacher (paper reading; sums over all episodes of all seeds).
select experiment, teacher,
       sum(followed_in_zone) / sum(instructions_in_zone) as followed_in_zone,
       sum(followed_out_zone) / sum(instructions_out_zone) as followed_out_zone,
       sum(instructions_in_zone)::bigint as instructions_in_zone
from episode_teachers where variant = 'paper' group by experiment, teacher order by experiment, teacher;

-- q3_trust_in_zone_at_the_last_episode: trust inside the zone at the last episode of each Exp 3
-- run (paper reading; mean over the zone's free cells).
select seed, sparsity, episode, trust_in_zone_t0, trust_out_zone_t0
from episodes where experiment = 'exp3' and variant = 'paper'
qualify row_number() over (partition by run_id order by episode desc) = 1
order by sparsity, seed;

-- q4_total_steps_per_condition: total steps and episodes to the end of training per experiment and
-- sparsity (paper reading and the no-teacher baseline; mean and sd over seeds). exp3-placement pools
-- its four zone placements here: group by "teachers.0.zones.0.path_fraction" to tell them apart.
select experiment, sparsity, count(*) as seeds, avg(total_steps) as mean_total_steps,
       stddev_samp(total_steps) as sd_total_steps, avg(episodes) as mean_episodes,
       avg(converged::int) as converged_fraction
from runs where status = 'complete' and variant in ('paper', 'no-teacher')
group by experiment, sparsity order by experiment, sparsity nulls last;

-- q5_exp2_trust_drop_after_the_swap: Exp 2 (paper reading), episodes after the swap (120) until the
-- trust inside the zone falls below the trust threshold (null: it never does), and the episode
-- length in the 20 episodes before / after the swap.
select e.run_id, e.sparsity, e.seed,
       min(e.episode) filter (where e.episode >= 120 and e.trust_in_zone_t0 < r."agent.trust_threshold") - 120
           as episodes_to_low_trust,
       avg(e.length) filter (where e.episode between 100 and 119) as length_before,
       avg(e.length) filter (where e.episode between 120 and 139) as length_after
from episodes e join runs r using (run_id)
where r.experiment = 'exp2' and r.variant = 'paper' and r.status = 'complete'
group by e.run_id, e.sparsity, e.seed order by e.sparsity, e.seed;

-- q6_exp4_trust_in_own_vs_other_zone: Exp 4 (paper reading), at the last episode, each teacher's mean
-- trust over the free cells of its own zone and of the other teacher's zone only. Per cell, the value
-- at the last episode is the latest of its rows in map_changes (arg_max over the episode): one
-- aggregate over the change rows, where the `maps` view would fill every episode of every run in.
with trust as (
    select m.run_id, m.teacher, m.cell, arg_max(m.value, m.episode) as value
    from map_changes m join cells c using (run_id, cell)
    where m.experiment = 'exp4' and m.variant = 'paper' and m.map = 'trust' and not c.wall
    group by m.run_id, m.teacher, m.cell),
own as (select t.* from trust t
        join zone_cells z on z.run_id = t.run_id and z.teacher = t.teacher and z.cell = t.cell),
other as (select t.* from trust t
          join zone_cells z on z.run_id = t.run_id and z.teacher = 1 - t.teacher and z.cell = t.cell
          anti join own o on o.run_id = t.run_id and o.teacher = t.teacher and o.cell = t.cell)
select n.run_id, n.name as teacher,
       (select avg(value) from own where own.run_id = n.run_id and own.teacher = n.teacher) as trust_own_zone,
       (select avg(value) from other where other.run_id = n.run_id and other.teacher = n.teacher) as trust_other_zone
from (select distinct z.run_id, z.teacher, z.name from zone_cells z join runs r using (run_id)
      where r.experiment = 'exp4' and r.variant = 'paper' and r.status = 'complete') n
order by n.run_id, n.teacher;

-- q7_gate_firing_inside_vs_outside: step level, how often the trust gate fires per step (replayed
-- samples whose trust was rewritten) and the mean trust the agent saw, inside vs outside teacher
-- 0's zone, per experiment of the paper (paper reading, a teacher who speaks: sparsity > 0). At
-- sparsity 0 the teacher is silent, and those runs are the longest (more than half of a store's
-- steps); exp3-placement's runs that a zone on a bottleneck traps are most of the rest.
select experiment, in_zone_t0 as in_zone, count(*) as steps,
       avg(trust_updates_t0::double) as gate_fires_per_step, avg(trust_t0) as mean_trust_seen,
       avg((chooser = 0)::int) as teacher_chose
from steps where variant = 'paper' and sparsity > 0 and experiment in ('exp1', 'exp2', 'exp3', 'exp4')
group by experiment, in_zone_t0 order by experiment, in_zone;

-- q8_trust_map_animation: the trust map over one Exp 3 run (paper reading; the frames an animation shows):
-- frames, shape, and the mean trust on the optimal path at the first, middle and last frame. The
-- frames are the episodes with a cell-0 row; a cell's value at a frame is its latest row up to it.
with run as (
    select run_id from runs where experiment = 'exp3' and variant = 'paper' and status = 'complete'
    order by path limit 1),
frames as (
    select m.run_id, m.episode, m.size, row_number() over (order by m.episode) - 1 as frame,
           count(*) over () as frames
    from map_changes m join run using (run_id) where m.map = 'trust' and m.teacher = 0 and m.cell = 0),
picks as (select * from frames where frame in (0, frames // 2, frames - 1)),
at_pick as (
    select p.run_id, p.episode, p.frames, p.size, m.cell, arg_max(m.value, m.episode) as value
    from picks p join map_changes m on m.run_id = p.run_id and m.episode <= p.episode
    where m.map = 'trust' and m.teacher = 0
    group by p.run_id, p.episode, p.frames, p.size, m.cell)
select a.run_id, a.episode, a.frames, '(' || a.size || ', ' || a.size || ')' as shape,
       avg(a.value) as mean_trust_on_optimal_path
from at_pick a join cells c on c.run_id = a.run_id and c.cell = a.cell and c.on_optimal_path
group by a.run_id, a.episode, a.frames, a.size order by a.episode;
