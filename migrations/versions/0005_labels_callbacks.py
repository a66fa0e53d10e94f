"""Labels on cases and runs (a ``labels`` JSON column on each, and the indexed ``labels`` table the
list filters read) and completion webhooks (``runs.callback_url``, the ``webhook_outbox`` the
run-ending transactions write, and ``webhook_deliveries``, one row per attempt).

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17 19:30:00
"""
from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op


revision: str = '0005'
down_revision: str | None = '0004'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('cases', schema=None) as batch_op:
        batch_op.add_column(sa.Column('labels', sa.JSON(), nullable=True))
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.add_column(sa.Column('labels', sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column('callback_url', sa.String(length=2000), nullable=True))
    op.create_table(
        'labels',
        sa.Column('subject', sa.String(length=16), nullable=False),
        sa.Column('subject_id', sa.String(length=36), nullable=False),
        sa.Column('key', sa.String(length=63), nullable=False),
        sa.Column('value', sa.String(length=200), nullable=False),
        sa.PrimaryKeyConstraint('subject', 'subject_id', 'key', name=op.f('pk_labels')),
    )
    op.create_index('ix_labels_subject_key_value', 'labels', ['subject', 'key', 'value', 'subject_id'])
    op.create_table(
        'webhook_outbox',
        sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
        sa.Column('run_id', sa.String(length=36), nullable=False),
        sa.Column('state', sa.String(length=16), nullable=False),
        sa.Column('attempts', sa.Integer(), nullable=False),
        sa.Column('next_attempt_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('lease_token', sa.String(length=64), nullable=True),
        sa.Column('lease_expires_at', sa.DateTime(timezone=True), nullable=True),
        sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(['run_id'], ['runs.id'], name=op.f('fk_webhook_outbox_run_id_runs'),
                                ondelete='CASCADE'),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_webhook_outbox')),
        sa.UniqueConstraint('run_id', name=op.f('uq_webhook_outbox_run_id')),
    )
    op.create_index('ix_webhook_outbox_state_next_attempt_at', 'webhook_outbox', ['state', 'next_attempt_at'])
    op.create_table(
        'webhook_deliveries',
        sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
        sa.Column('run_id', sa.String(length=36), nullable=False),
        sa.Column('attempt', sa.Integer(), nullable=False),
        sa.Column('attempted_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('status_code', sa.Integer(), nullable=True),
        sa.Column('error', sa.Text(), nullable=True),
        sa.Column('duration_ms', sa.Float(), nullable=False),
        sa.ForeignKeyConstraint(['run_id'], ['runs.id'], name=op.f('fk_webhook_deliveries_run_id_runs'),
                                ondelete='CASCADE'),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_webhook_deliveries')),
    )
    op.create_index(op.f('ix_webhook_deliveries_run_id'), 'webhook_deliveries', ['run_id'])


def downgrade() -> None:
    op.drop_index(op.f('ix_webhook_deliveries_run_id'), table_name='webhook_deliveries')
    op.drop_table('webhook_deliveries')
    op.drop_index('ix_webhook_outbox_state_next_attempt_at', table_name='webhook_outbox')
    op.drop_table('webhook_outbox')
    op.drop_index('ix_labels_subject_key_value', table_name='labels')
    op.drop_table('labels')
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.drop_column('callback_url')
        batch_op.drop_column('labels')
    with op.batch_alter_table('cases', schema=None) as batch_op:
        batch_op.drop_column('labels')
