"""Sharded Monte Carlo: ``mc_plans`` (a split run's FOSM part and plan), ``mc_shards`` (the shard
queue and each shard's partial reduction) and ``run_executions.shard`` (which shard a claim ran).

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-14 17:50:00
"""
from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0003'
down_revision: str | None = '0002'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('mc_plans',
    sa.Column('run_id', sa.String(length=36), nullable=False),
    sa.Column('seed', sa.BigInteger(), nullable=False),
    sa.Column('block_size', sa.Integer(), nullable=False),
    sa.Column('shards', sa.Integer(), nullable=False),
    sa.Column('edges', sa.JSON(), nullable=False),
    sa.Column('head', sa.JSON(), nullable=False),
    sa.Column('fosm_ok', sa.Boolean(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(['run_id'], ['runs.id'], name=op.f('fk_mc_plans_run_id_runs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('run_id', name=op.f('pk_mc_plans'))
    )
    op.create_table('mc_shards',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('run_id', sa.String(length=36), nullable=False),
    sa.Column('index', sa.Integer(), nullable=False),
    sa.Column('block_start', sa.Integer(), nullable=False),
    sa.Column('block_stop', sa.Integer(), nullable=False),
    sa.Column('status', sa.String(length=16), nullable=False),
    sa.Column('attempts', sa.Integer(), nullable=False),
    sa.Column('lease_token', sa.String(length=64), nullable=True),
    sa.Column('lease_expires_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('worker_id', sa.String(length=100), nullable=True),
    sa.Column('started_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
    sa.Column('partial', sa.JSON(), nullable=True),
    sa.Column('error', sa.JSON(), nullable=True),
    sa.ForeignKeyConstraint(['run_id'], ['runs.id'], name=op.f('fk_mc_shards_run_id_runs'), ondelete='CASCADE'),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_mc_shards')),
    sa.UniqueConstraint('run_id', 'index', name='uq_mc_shards_run_id_index')
    )
    with op.batch_alter_table('mc_shards', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_mc_shards_run_id'), ['run_id'], unique=False)
        batch_op.create_index('ix_mc_shards_status_run_id', ['status', 'run_id'], unique=False)

    with op.batch_alter_table('run_executions', schema=None) as batch_op:
        batch_op.add_column(sa.Column('shard', sa.Integer(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('run_executions', schema=None) as batch_op:
        batch_op.drop_column('shard')

    with op.batch_alter_table('mc_shards', schema=None) as batch_op:
        batch_op.drop_index('ix_mc_shards_status_run_id')
        batch_op.drop_index(batch_op.f('ix_mc_shards_run_id'))

    op.drop_table('mc_shards')
    op.drop_table('mc_plans')
