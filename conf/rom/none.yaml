method: none
order: 5
orders: []
