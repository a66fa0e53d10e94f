"""Parameter studies (issue 16 items 2 and 5): the ``studies`` table; ``runs.study_id``,
``runs.point_index`` and ``runs.queue_rank`` (a study's points are runs of the one queue, claimed
by ``(queue_rank, created_at, id)``, with an index in that order); and the study subject of the
completion webhook (``webhook_outbox.study_id``, ``webhook_deliveries.study_id``, their
``run_id`` now nullable).

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17 21:30:00
"""
from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0006'
down_revision: str | None = '0005'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        'studies',
        sa.Column('id', sa.String(length=36), nullable=False),
        sa.Column('case_id', sa.String(length=36), nullable=False),
        sa.Column('name', sa.String(length=200), nullable=False),
        sa.Column('spec', sa.JSON(), nullable=False),
        sa.Column('design', sa.JSON(), nullable=False),
        sa.Column('status', sa.String(length=16), nullable=False),
        sa.Column('points', sa.Integer(), nullable=False),
        sa.Column('finished_points', sa.Integer(), nullable=False),
        sa.Column('cancel_requested', sa.Boolean(), nullable=False),
        sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
        sa.Column('finished_at', sa.DateTime(timezone=True), nullable=True),
        sa.Column('owner_id', sa.String(length=36), nullable=True),
        sa.Column('idempotency_key', sa.String(length=200), nullable=True),
        sa.Column('request_hash', sa.String(length=64), nullable=True),
        sa.Column('idempotency_scope', sa.String(length=36), server_default='', nullable=False),
        sa.Column('labels', sa.JSON(), nullable=True),
        sa.Column('callback_url', sa.String(length=2000), nullable=True),
        sa.ForeignKeyConstraint(['case_id'], ['cases.id'], name=op.f('fk_studies_case_id_cases')),
        sa.ForeignKeyConstraint(['owner_id'], ['api_keys.id'], name=op.f('fk_studies_owner_id_api_keys')),
        sa.PrimaryKeyConstraint('id', name=op.f('pk_studies')),
        sa.UniqueConstraint('idempotency_scope', 'idempotency_key', name=op.f('uq_studies_idempotency_scope')),
    )
    op.create_index(op.f('ix_studies_case_id'), 'studies', ['case_id'])
    op.create_index(op.f('ix_studies_owner_id'), 'studies', ['owner_id'])
    op.create_index('ix_studies_created_at_id', 'studies', ['created_at', 'id'])

    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.add_column(sa.Column('study_id', sa.String(length=36), nullable=True))
        batch_op.add_column(sa.Column('point_index', sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column('queue_rank', sa.Integer(), server_default='0', nullable=False))
        batch_op.create_foreign_key(batch_op.f('fk_runs_study_id_studies'), 'studies', ['study_id'], ['id'])
        batch_op.create_index(batch_op.f('ix_runs_study_id'), ['study_id'])
        batch_op.create_index('ix_runs_status_queue_rank_created_at_id', ['status', 'queue_rank', 'created_at', 'id'])

    with op.batch_alter_table('webhook_outbox', schema=None) as batch_op:
        batch_op.alter_column('run_id', existing_type=sa.String(length=36), nullable=True)
        batch_op.add_column(sa.Column('study_id', sa.String(length=36), nullable=True))
        batch_op.create_foreign_key(batch_op.f('fk_webhook_outbox_study_id_studies'), 'studies', ['study_id'],
                                    ['id'], ondelete='CASCADE')
        batch_op.create_unique_constraint(batch_op.f('uq_webhook_outbox_study_id'), ['study_id'])

    with op.batch_alter_table('webhook_deliveries', schema=None) as batch_op:
        batch_op.alter_column('run_id', existing_type=sa.String(length=36), nullable=True)
        batch_op.add_column(sa.Column('study_id', sa.String(length=36), nullable=True))
        batch_op.create_foreign_key(batch_op.f('fk_webhook_deliveries_study_id_studies'), 'studies',
                                    ['study_id'], ['id'], ondelete='CASCADE')
        batch_op.create_index(batch_op.f('ix_webhook_deliveries_study_id'), ['study_id'])


def downgrade() -> None:
    op.execute("DELETE FROM webhook_deliveries WHERE run_id IS NULL")
    op.execute("DELETE FROM webhook_outbox WHERE run_id IS NULL")
    with op.batch_alter_table('webhook_deliveries', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_webhook_deliveries_study_id'))
        batch_op.drop_constraint(batch_op.f('fk_webhook_deliveries_study_id_studies'), type_='foreignkey')
        batch_op.drop_column('study_id')
        batch_op.alter_column('run_id', existing_type=sa.String(length=36), nullable=False)
    with op.batch_alter_table('webhook_outbox', schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f('uq_webhook_outbox_study_id'), type_='unique')
        batch_op.drop_constraint(batch_op.f('fk_webhook_outbox_study_id_studies'), type_='foreignkey')
        batch_op.drop_column('study_id')
        batch_op.alter_column('run_id', existing_type=sa.String(length=36), nullable=False)
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.drop_index('ix_runs_status_queue_rank_created_at_id')
        batch_op.drop_index(batch_op.f('ix_runs_study_id'))
        batch_op.drop_constraint(batch_op.f('fk_runs_study_id_studies'), type_='foreignkey')
        batch_op.drop_column('queue_rank')
        batch_op.drop_column('point_index')
        batch_op.drop_column('study_id')
    op.drop_index('ix_studies_created_at_id', table_name='studies')
    op.drop_index(op.f('ix_studies_owner_id'), table_name='studies')
    op.drop_index(op.f('ix_studies_case_id'), table_name='studies')
    op.drop_table('studies')
