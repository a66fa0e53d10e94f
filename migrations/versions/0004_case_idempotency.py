"""Idempotency-Key on POST /v1/cases: ``cases.idempotency_key``, ``request_hash`` and
``idempotency_scope`` (the owner id or '', as for runs), unique per scope and key.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17 19:00:00
"""
from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0004'
down_revision: str | None = '0003'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table('cases', schema=None) as batch_op:
        batch_op.add_column(sa.Column('idempotency_key', sa.String(length=200), nullable=True))
        batch_op.add_column(sa.Column('request_hash', sa.String(length=64), nullable=True))
        batch_op.add_column(sa.Column('idempotency_scope', sa.String(length=36), server_default='',
                                      nullable=False))
        batch_op.create_unique_constraint(batch_op.f('uq_cases_idempotency_scope'),
                                          ['idempotency_scope', 'idempotency_key'])


def downgrade() -> None:
    with op.batch_alter_table('cases', schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f('uq_cases_idempotency_scope'), type_='unique')
        batch_op.drop_column('idempotency_scope')
        batch_op.drop_column('request_hash')
        batch_op.drop_column('idempotency_key')
