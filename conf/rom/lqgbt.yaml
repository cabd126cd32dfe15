method: lqgbt
order: 5
orders: []
