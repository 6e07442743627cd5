# Every airborne step costs, landing stops the cost: arriving earlier is never worse (SPEC §3.2).
preset: delivery
